"""Screen one learner setting on one or more seeds: success, steps ÷ IK, updates and run
seconds at every evaluation (``lapjax.bench.sample_efficiency.run_lapjax``: programs
compiled ahead of time, so run seconds and compile are apart).

    python benchmarks/screen.py NAME PRESET [KEY=VALUE ...] [eval=N] [nseeds=N] [json=FILE]

``KEY=VALUE`` are settings-table overrides as for ``lapjax train --set``; ``eval`` is the
env steps between evaluations (default: the preset's ``eval_every``), ``nseeds`` the
number of vmapped seeds (0 … N − 1), ``json`` a file for the curves.  Evaluation: the
1,000 lesions of lesion seed 0, the default task.  The screens of
docs/results/cheap_learning.md §7 ran with this script.
"""

import json
import sys

from lapjax.bench.sample_efficiency import run_lapjax
from lapjax.train import presets


def main(argv: list[str]) -> None:
    name, preset = argv[0], argv[1]
    over = {}
    for a in argv[2:]:
        k, v = a.split("=", 1)
        over[k] = presets.parse_value(v)
    ev = over.pop("eval", None)
    nseeds = int(over.pop("nseeds", 1))
    out = over.pop("json", None)
    s = presets.apply_overrides(presets.preset(preset), over)
    res = run_lapjax(name, s, seeds=nseeds, eval_every=int(ev or s["eval_every"]), eval_n=1000,
                     lesion_seed=0, log=lambda m: print(m, flush=True))
    print(f"compile {res['compile_s']:.1f} s")
    if out:
        with open(out, "w") as fh:
            json.dump({"name": name, "preset": preset,
                       "over": {k: list(v) if isinstance(v, tuple) else v for k, v in over.items()},
                       "compile_s": res["compile_s"], "curves": res["curves"]}, fh, indent=1)
    for seed, curve in res["curves"].items():
        for p in curve:
            print(f"{name} s{seed} {p['env_steps']:>8} upd {p['updates']:>7} wall {p['wall_s']:6.1f} "
                  f"succ {p['success_rate']:.3f} ratio {p['median_ratio_to_min']:.3f}", flush=True)


if __name__ == "__main__":
    main(sys.argv[1:])
