"""Add the methods of one ``lapjax bench sample-efficiency`` directory to a validation result
directory, renaming methods whose name changed since they ran:

    python benchmarks/heldout_merge.py DEST SRC [--rename OLD=NEW ...] [--rename-src OLD=NEW ...]
        [--order M1,M2,...]

``DEST`` (e.g. ``docs/results/heldout``) and ``SRC`` must share the protocol of the
invocation (seeds, seed offset, lesion seed, evaluation set and task; each method's row
keeps its own seeds, interval and budget). ``--rename`` renames a method of ``DEST``,
``--rename-src`` one of ``SRC``: a method renamed because the preset it ran changed name,
not settings, as the benchmark itself does when it reuses a result file of an old name.
A method of ``SRC`` replaces the one of the same name in ``DEST``. ``results.json``,
``curves.csv`` and the training episodes (``episodes.csv`` or ``episodes.csv.gz``) are
rewritten in ``--order`` (default: ``SRC``'s methods, then ``DEST``'s).
"""

from __future__ import annotations

import argparse
import csv
import gzip
import io
import json
import sys
from pathlib import Path

from lapjax import jsonout

SHARED = ("seeds", "seed_offset", "eval_n", "lesion_seed", "task", "smoke")


def _pairs(items: list[str], flag: str) -> dict[str, str]:
    out = {}
    for it in items or []:
        if "=" not in it:
            sys.exit(f"{flag}: got {it!r}, allowed OLD=NEW")
        old, new = it.split("=", 1)
        out[old] = new
    return out


def _episodes(d: Path) -> tuple[Path | None, list[list[str]]]:
    for name in ("episodes.csv.gz", "episodes.csv"):
        p = d / name
        if p.exists():
            opener = gzip.open if name.endswith(".gz") else open
            with opener(p, "rt", newline="") as fh:
                return p, list(csv.reader(fh))
    return None, []


def _csv(path: Path) -> list[list[str]]:
    with open(path, newline="") as fh:
        return list(csv.reader(fh))


def merge(dest: Path, src: Path, rename: dict, rename_src: dict, order: list[str] | None):
    rd, rs = (json.loads((d / "results.json").read_text()) for d in (dest, src))
    for k in SHARED:
        if rd["protocol"].get(k) != rs["protocol"].get(k):
            sys.exit(f"protocol {k}: {dest} has {rd['protocol'].get(k)!r}, "
                     f"{src} has {rs['protocol'].get(k)!r}; allowed the same")
    for m in rd["methods"]:
        m["method"] = rename.get(m["method"], m["method"])
    for m in rs["methods"]:
        m["method"] = rename_src.get(m["method"], m["method"])
    new = [m["method"] for m in rs["methods"]]
    rows = {m["method"]: m for m in rd["methods"] if m["method"] not in new}
    rows.update({m["method"]: m for m in rs["methods"]})
    names = order or new + [m["method"] for m in rd["methods"] if m["method"] not in new]
    if sorted(names) != sorted(rows):
        sys.exit(f"--order: got {','.join(names)}, allowed the methods {','.join(sorted(rows))}")
    rd["methods"] = [rows[m] for m in names]
    (dest / "results.json").write_text(jsonout.dumps(rd, indent=1))  # as the benchmark writes it

    def table(dest_rows, src_rows):
        head = dest_rows[0]
        if src_rows and src_rows[0] != head:
            sys.exit(f"columns differ: {head} against {src_rows[0]}")
        by: dict[str, list] = {m: [] for m in names}
        for r in dest_rows[1:]:
            m = rename.get(r[0], r[0])
            if m not in new:  # SRC's rows replace a method of the same name
                by[m].append([m] + r[1:])
        for r in src_rows[1:]:
            m = rename_src.get(r[0], r[0])
            by[m].append([m] + r[1:])
        return [head] + [r for m in names for r in by[m]]

    curves = table(_csv(dest / "curves.csv"), _csv(src / "curves.csv"))
    with open(dest / "curves.csv", "w", newline="") as fh:
        csv.writer(fh, lineterminator="\n").writerows(curves)
    pd, ed = _episodes(dest)
    _, es = _episodes(src)
    if pd is not None and (ed or es):
        rows_ = table(ed, es)
        buf = io.StringIO()
        csv.writer(buf, lineterminator="\n").writerows(rows_)
        if pd.name.endswith(".gz"):
            with gzip.GzipFile(pd, "wb", mtime=0) as fh:  # the same bytes for the same rows
                fh.write(buf.getvalue().encode())
        else:
            pd.write_text(buf.getvalue())
    return names


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("dest", type=Path)
    p.add_argument("src", type=Path)
    p.add_argument("--rename", action="append", default=[])
    p.add_argument("--rename-src", action="append", default=[])
    p.add_argument("--order", default=None)
    a = p.parse_args(argv)
    names = merge(a.dest, a.src, _pairs(a.rename, "--rename"), _pairs(a.rename_src, "--rename-src"),
                  a.order.split(",") if a.order else None)
    print("methods:", ", ".join(names))


if __name__ == "__main__":
    main()
