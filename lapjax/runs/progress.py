"""The progress line of ``lapjax train`` and ``lapjax sweep``: one tqdm bar on stderr.

It counts env steps (all runs) against the total and shows, after every chunk, the
success of the episodes that ended in it, their mean return and the speed when known,
and the latest mean evaluation success.  Disabled (``enabled=False``: ``--no-progress``,
``--json``, or a process other than 0) it does nothing.
"""

from __future__ import annotations


class Progress:
    def __init__(self, total: int, initial: int = 0, desc: str = "", enabled: bool = True):
        self.bar = None
        if enabled:
            from tqdm import tqdm

            self.bar = tqdm(total=total, initial=min(initial, total), unit="step", desc=desc,
                            dynamic_ncols=True)

    def chunk(self, info: dict) -> None:
        """After a chunk: ``info`` has ``env_steps`` (this chunk's), ``success``, and
        optionally ``reward``, ``steps_per_s`` and ``eval`` (None before the first)."""
        if self.bar is None:
            return
        self.bar.update(info["env_steps"])
        post = {"success": f"{info['success']:.2f}"}
        if info.get("reward") is not None:
            post["reward"] = f"{info['reward']:.1f}"
        if info.get("steps_per_s") is not None:
            post["steps/s"] = f"{info['steps_per_s']:.0f}"
        if info.get("eval") is not None:
            post["eval"] = f"{info['eval']:.2f}"
        self.bar.set_postfix(post)

    def describe(self, desc: str) -> None:
        if self.bar is not None:
            self.bar.set_description(desc)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()
            self.bar = None

    def __enter__(self) -> "Progress":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
