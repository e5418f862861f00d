"""Statistics and figures from arrays and run files: interval estimates (:mod:`.stats`),
a sweep's report (:mod:`.sweep_report`), a run's learning curves (:mod:`.curves`) and the
planner figures (:mod:`.plotting`).  Imports nothing from the training layers."""
