import time, json, gridsolver
from pathlib import Path
from reachbench.core.grid import Grid
from reachbench.core.systems import make_system
from reachbench.harness.runners.grid import cached_solve
from reachbench.harness.store import ResultStore
from reachbench.evaluation.resolution.reference_error import estimate_reference_error
system = make_system("dubins3d", {"set_mode": "reach"})
st = gridsolver.SolverSettings.with_accuracy("very_high")
store = ResultStore(Path("results/cache"))
out = {}
vfs = {}
for n in (101, 67, 51):
    t = time.perf_counter()
    vf, _, hit = cached_solve(store, system, Grid.for_system(system, n), [0.0, system.horizon], st, "brt")
    vfs[n] = vf; out[n] = {"s": time.perf_counter() - t, "cache_hit": hit}
for coarse in ((51,), (67,), (67, 51)):
    e = estimate_reference_error(vfs[101], [vfs[c] for c in coarse])
    out[str(coarse)] = {"band_rms": e.band_rms, "band_max": e.band_max, "value_rms": e.value_rms, "value_max": e.value_max,
                        "sign_uncertain_pct": e.volume_uncertainty_pct, "order": e.order, "brt": e.brt_volume_pct, "method": e.method}
print(json.dumps(out, indent=1, default=str))
