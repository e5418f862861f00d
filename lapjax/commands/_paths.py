"""Output-path checks shared by the commands, done before any work is started."""

from __future__ import annotations

import os
from pathlib import Path

from lapjax.errors import InputError


def image_suffixes() -> tuple[str, ...]:
    """File suffixes matplotlib can write (``.png``, ``.pdf``, ``.svg``, ...)."""
    from matplotlib.backend_bases import FigureCanvasBase

    return tuple(sorted("." + k for k in FigureCanvasBase.get_supported_filetypes()))


def check_output_file(flag: str, path, suffixes: tuple[str, ...]) -> None:
    """Refuse an output file whose suffix is not one of ``suffixes`` or whose directory
    does not exist or is not writable; ``flag`` names the option in the message."""
    p = Path(path)
    if p.suffix.lower() not in suffixes:
        allowed = suffixes[0] if len(suffixes) == 1 else ", ".join(suffixes)
        raise InputError(f"{flag}: got {str(path)!r}, allowed a file name ending in {allowed}")
    parent = p.parent if str(p.parent) else Path(".")
    if not parent.is_dir():
        raise InputError(f"{flag}: got {str(path)!r}, allowed a file in an existing directory "
                         f"({str(parent)!r} does not exist)")
    if not os.access(parent, os.W_OK):
        raise InputError(f"{flag}: got {str(path)!r}, allowed a file in a writable directory")
    if p.is_dir():
        raise InputError(f"{flag}: got {str(path)!r}, allowed a file name (it is a directory)")
