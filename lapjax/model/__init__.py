"""The paper's geometry, no learning: the insufflated abdomen (:mod:`.abdomen`), the
preoperative planner (:mod:`.planner`: candidate incisions, crank conditions, optimum
incision and entry angle), the telecentric mechanism's kinematics (:mod:`.kinematics`),
the analytic-IK controller (:mod:`.baseline`) and a float64 reference planner
(:mod:`.reference`).  Imports only :mod:`lapjax.errors` from lapjax."""
