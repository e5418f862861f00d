"""The golden files themselves (tests/golden.py; the comparisons run beside the tests
that train the runs): every family is there, with rows, and the families differ."""

import json

from golden import FAMILIES, GOLDEN, fingerprint


def test_every_family_has_its_files():
    assert set(json.loads((GOLDEN / "ENV.json").read_text())) == set(fingerprint())
    for family, names in FAMILIES.items():
        for name in names:
            assert (GOLDEN / family / name).read_bytes().count(b"\n") > 1, (family, name)


def test_the_families_differ():
    """A file that every setting would write passes a byte comparison trivially."""
    seen = {(GOLDEN / f / "metrics.csv").read_bytes() for f in FAMILIES}
    assert len(seen) == len(FAMILIES)
