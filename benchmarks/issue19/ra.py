import sys, time, json, numpy as np, torch, neural
from reachbench.core.systems import make_system
torch.set_num_threads(1)
name = sys.argv[1]; steps = int(sys.argv[2]); seeds = [int(s) for s in sys.argv[3].split(",")]
rules = sys.argv[4].split(",")
extra = dict(a.split("=",1) for a in sys.argv[5:])
params = {"d_max": 0.0, "radius": 0.25} if name == "integrator2d" else {}
system = make_system(name, params)
prob = system.default_problem
T = system.horizon
n = system.state_dim
g = np.linspace(-system.extent, system.extent, 161 if n == 2 else 2001)
x = np.stack([a.ravel() for a in np.meshgrid(*([g]*n), indexing="ij")], axis=1)
xs = tuple(x[:, i] for i in range(n))
exact = system.exact_value(xs, T, prob, np)
b = system.target(xs, np)
if prob == "brat": b = np.maximum(b, system.obstacle(xs, np))
for rule in rules:
  for seed in seeds:
    cfg = neural.resolve_profile("ci", {"steps": steps, "negative_weight": 4.0, "negative_weight_until": 0.7,
        "negative_weight_final": 1.5, "reach_weighting": rule, **extra})
    t=time.perf_counter()
    m = neural.train(system, cfg, f"ra/{name}{rule}{seed}", problem=prob, seed=seed, threads=1).model
    with torch.no_grad():
        v = m(torch.tensor(x, dtype=torch.float32), T*torch.ones(len(x))).numpy()
    v = np.minimum(v, system.target(xs, np)) if prob == "brt" else np.maximum(np.minimum(v, system.target(xs, np)), system.obstacle(xs, np))
    print(json.dumps(dict(sys=name, rule=rule, seed=seed, steps=steps, mse=float(np.mean((v-exact)**2)),
        fr=100*float(np.mean((v<=0)&(exact>0))), fu=100*float(np.mean((v>0)&(exact<=0))),
        vol_ref=100*float(np.mean(exact<=0)), vol=100*float(np.mean(v<=0)), bc=100*float(np.mean(b<=0)), t=round(time.perf_counter()-t,1), **extra)), flush=True)
