import sys, time, json, numpy as np, torch, neural
from reachbench.core.systems import make_system
torch.set_num_threads(1)
steps = int(sys.argv[1]); seeds = [int(s) for s in sys.argv[2].split(",")]
rules = sys.argv[3].split(",")
extra = dict(a.split("=",1) for a in sys.argv[4:])
system = make_system("integrator2d", {"d_max": 0.0, "radius": 0.25})
g = np.linspace(-2.0, 2.0, 161)
x = np.stack([a.ravel() for a in np.meshgrid(g, g, indexing="ij")], axis=1)
exact = system.exact_value((x[:, 0], x[:, 1]), 1.0, "brt", np)
for rule in rules:
  for seed in seeds:
    cfg = neural.resolve_profile("ci", {"steps": steps, "negative_weight": 4.0, "negative_weight_until": 0.7,
        "negative_weight_final": 1.5, "reach_weight_final": 1.5, "reach_weighting": rule, **extra})
    t=time.perf_counter()
    m = neural.train(system, cfg, f"integ/{rule}{seed}", seed=seed, threads=1).model
    with torch.no_grad():
        v = m(torch.tensor(x, dtype=torch.float32), torch.ones(len(x))).numpy()
    v = np.minimum(v, system.target((x[:,0],x[:,1]), np))
    print(json.dumps(dict(rule=rule, seed=seed, steps=steps, mse=float(np.mean((v-exact)**2)),
        fr=100*float(np.mean((v<=0)&(exact>0))), fu=100*float(np.mean((v>0)&(exact<=0))),
        vol_ref=100*float(np.mean(exact<=0)), vol=100*float(np.mean(v<=0)), t=time.perf_counter()-t, **extra)), flush=True)
