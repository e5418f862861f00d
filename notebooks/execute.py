"""Execute the notebook studies on a real Jupyter kernel (nbclient + ipykernel).

    python notebooks/execute.py                      # every notebook, full scale, in place
    python notebooks/execute.py notebooks/X.ipynb    # one notebook
    python notebooks/execute.py --small --out DIR    # scaled down (LAPJAX_SMALL=1), copies to DIR

The kernel is the Python that runs this script (the project's virtual environment), so
no kernel has to be installed for the user: a kernelspec pointing at ``sys.executable``
is written to a temporary directory and handed to nbclient's kernel manager.  Its
environment carries ``LAPJAX_SMALL`` and ``LAPJAX_NOTEBOOK_OUT`` (where a notebook writes
its figures and run directories).  The first code cell of each notebook states its scale,
the machine and the measured wall time; ``make notebooks`` runs this script at full scale.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
KERNEL_NAME = "lapjax-python3"


def write_kernelspec(root: Path, env: dict[str, str]) -> Path:
    """A kernelspec directory under ``root`` whose kernel is this Python with ``env``."""
    kdir = root / "kernels" / KERNEL_NAME
    kdir.mkdir(parents=True, exist_ok=True)
    spec = {"argv": [sys.executable, "-m", "ipykernel_launcher", "-f", "{connection_file}"],
            "display_name": "Python 3 (lapjax)", "language": "python", "env": env,
            "metadata": {"debugger": False}}
    (kdir / "kernel.json").write_text(json.dumps(spec, indent=1))
    return kdir.parent


def execute(path: Path, *, env: dict[str, str], cwd: Path, timeout: int = 1800,
            save_to: Path | None = None):
    """Run every cell of ``path`` on a fresh kernel; raise on the first cell error.

    Returns the executed notebook (``nbformat.NotebookNode``); ``save_to`` writes it.
    """
    import nbformat
    from jupyter_client.kernelspec import KernelSpecManager
    from jupyter_client.manager import KernelManager
    from nbclient import NotebookClient

    nb = nbformat.read(path, as_version=4)
    with tempfile.TemporaryDirectory(prefix="lapjax-kernel-") as tmp:
        ksm = KernelSpecManager(kernel_dirs=[str(write_kernelspec(Path(tmp), env))])
        km = KernelManager(kernel_name=KERNEL_NAME, kernel_spec_manager=ksm)
        nb.metadata["kernelspec"] = {"name": "python3", "display_name": "Python 3",
                                     "language": "python"}
        client = NotebookClient(nb, km=km, timeout=timeout, kernel_name=KERNEL_NAME,
                                resources={"metadata": {"path": str(cwd)}})
        client.execute()
    nb.metadata["kernelspec"] = {"name": "python3", "display_name": "Python 3",
                                 "language": "python"}
    if save_to is not None:
        nbformat.write(nb, save_to)
    return nb


def kernel_env(*, small: bool, out: Path, fast_compile: bool = False) -> dict[str, str]:
    """Environment of a notebook kernel: the caller's, plus the study switches."""
    env = {"LAPJAX_SMALL": "1" if small else "0", "LAPJAX_NOTEBOOK_OUT": str(out),
           "MPLBACKEND": "Agg", "PYTHONUNBUFFERED": "1"}
    if fast_compile:  # tiny scaled-down programs: compile time dominates, skip XLA passes
        env["JAX_DISABLE_MOST_OPTIMIZATIONS"] = "1"
    return env


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("notebooks", nargs="*", type=Path, help="default: notebooks/*.ipynb")
    ap.add_argument("--small", action="store_true", help="LAPJAX_SMALL=1 (scaled down)")
    ap.add_argument("--out", type=Path, default=None,
                    help="figures and runs directory (default runs/notebooks/NAME); with "
                         "--small the executed notebooks are written here, not in place")
    ap.add_argument("--timeout", type=int, default=1800, help="seconds per cell")
    args = ap.parse_args(argv)
    paths = args.notebooks or sorted(HERE.glob("*.ipynb"))
    repo = HERE.parent
    for path in paths:
        path = path.resolve()
        out = (args.out or repo / "runs" / "notebooks") / path.stem
        out.mkdir(parents=True, exist_ok=True)
        t0 = time.perf_counter()
        print(f"{path.name}: executing ({'small' if args.small else 'full scale'}) ...",
              file=sys.stderr, flush=True)
        execute(path, env=kernel_env(small=args.small, out=out, fast_compile=args.small),
                cwd=path.parent, timeout=args.timeout,
                save_to=out / path.name if args.small else path)
        print(f"{path.name}: done in {time.perf_counter() - t0:.0f} s (figures in {out})",
              file=sys.stderr, flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
