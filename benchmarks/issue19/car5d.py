"""car5d BRAT: two small float32 WENO5 solves, timed; Richardson error bar of the finer; memory estimates."""
import json, os, sys, time, resource
import numpy as np
import gridsolver
from gridsolver.memory import estimate_bytes
from reachbench.core.grid import Grid
from reachbench.core.systems import make_system
from reachbench.evaluation.resolution.reference_error import estimate_reference_error
car = make_system("car5d")
settings = gridsolver.SolverSettings.with_accuracy("very_high", dtype="float32")
out = {"load_start": os.getloadavg()}
sols = {}
for shape in [tuple(int(v) for v in s.split("x")) for s in sys.argv[1:]]:
    grid = Grid.for_system(car, shape)
    t0, c0 = time.perf_counter(), time.process_time()
    vf = gridsolver.solve(car, grid, [0.0, 4.0], settings)
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    steps = getattr(vf, "n_steps", None)
    sols[shape] = vf
    out[str(shape)] = {"nodes": grid.size, "wall_s": wall, "cpu_s": cpu, "steps": steps,
        "feasible_pct": 100 * float(np.mean(vf.final <= 0)), "est_bytes": estimate_bytes(grid, settings, 2),
        "maxrss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, "load": os.getloadavg()}
    print(json.dumps(out[str(shape)]), flush=True)
shapes = list(sols)
if len(shapes) >= 2:
    e = estimate_reference_error(sols[shapes[-1]], [sols[shapes[-2]]], band_width=0.5)
    out["error_bar"] = {"fine": shapes[-1], "coarse": shapes[-2], "band_max": e.band_max, "band_rms": e.band_rms,
        "value_rms": e.value_rms, "sign_uncertain_pct": e.volume_uncertainty_pct, "ratio": e.ratio, "method": e.method}
    print(json.dumps(out["error_bar"], default=str), flush=True)
json.dump(out, open("car5d_" + "x".join(sys.argv[-1:]) + ".json", "w"), default=str, indent=1)
