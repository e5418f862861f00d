"""Learners, independent of the task: DDPG/TD3 networks, losses, one update and the
exploration processes (:mod:`.ddpg`), the ring and brax replay buffers (:mod:`.replay`)
and hindsight relabelling with n-step returns (:mod:`.her`)."""
