"""Side-by-side benchmarks, run by ``lapjax bench planner|env|learner``.

Each benchmark module exposes ``add_arguments(parser)`` and ``run(args) -> int``.
Speed claims are ratios measured in the same run on the same machine.
:mod:`.planning_study` is the runner of the ``planning_by_gradient`` study (no RL, seconds to
minutes on a CPU; ``python -m lapjax.bench.planning_study --out DIR``).
"""
