"""The RL task on top of :mod:`lapjax.model`: the brax environment
(:mod:`.laparoscope`: ``LaparoscopeEnv``, ``EnvParams``), the lesion task and its
success test (:mod:`.task`), observation descriptors (:mod:`.descriptors`), rewards
(:mod:`.rewards`), frames of the mechanism (:mod:`.render`) and the gymnasium adapter
(:mod:`.gym_adapter`, registered lazily by :mod:`._gymreg`)."""
