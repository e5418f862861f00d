"""Host side of training: devices and processes (:mod:`.devices`), the chunk driver
(:mod:`.driver`), the run directory format (:mod:`.rundir`), orbax checkpoints
(:mod:`.checkpoint`), the directory lock (:mod:`.runlock`), progress output
(:mod:`.progress`), sweep files (:mod:`.sweep`) and experiment tracking
(:mod:`.tracking`)."""
