"""Training, as one import: the names of :mod:`lapjax.program`, :mod:`lapjax.driver` and
:mod:`lapjax.rundir` re-exported, so ``from lapjax.training import ...`` keeps working.

* :mod:`lapjax.program` -- the pure jitted program: ``make_train(config, env)`` ->
  init / chunk / evaluate, ``TrainConfig``, ``HParams``, ``TrainState``, budgets and the
  per-process program cache;
* :mod:`lapjax.driver` -- the host driver: ``run_training`` (chunk loop, progress, CSVs,
  checkpoints, Ctrl-C, device placement and sharding);
* :mod:`lapjax.rundir` -- the run-directory format: ``RUN_FORMAT``, the CSV fields,
  ``read_run_record``, ``load_run``, ``load_run_policy``.

New code should import from those modules; this one only keeps older imports working.
"""

from __future__ import annotations

from lapjax.driver import (  # noqa: F401
    Interrupted,
    NonFiniteLoss,
    check_finite,
    episode_rows,
    run_training,
)
from lapjax.evaluation import EvalOut, eval_keys, summarize_eval  # noqa: F401
from lapjax.program import (  # noqa: F401
    Budget,
    ChunkOut,
    HParams,
    Program,
    TrainConfig,
    Trainer,
    TrainState,
    budget,
    build_config,
    build_env,
    build_hparams,
    chunk_program,
    compile_program,
    make_train,
    policy_params,
    program_for,
    replace_config,
    run_keys,
    run_table,
)
from lapjax.rundir import (  # noqa: F401
    CSV_NEWLINE,
    EVAL_FIELDS,
    METRIC_FIELDS,
    RUN_FORMAT,
    load_run,
    load_run_policy,
    read_run_record,
)
