"""The benchmark's splits of training seeds and evaluation lesions, and the test split's seal.

``development`` (seeds 0 .., lesion seed 0), ``validation`` (seeds 100 .., lesion seed 1)
and ``test`` (seeds 1000-1009, lesion seed 2).  The test split is sealed:
:func:`check_sealed` refuses it to ``lapjax train``, ``lapjax sweep`` and ``lapjax
evaluate``; only ``lapjax bench sample-efficiency --split test`` (:mod:`lapjax.bench.splits`,
which keeps its ledger) trains or evaluates there.
"""

from __future__ import annotations

from lapjax.errors import InputError

SPLITS = {"development": {"seed_offset": 0, "lesion_seed": 0},
          "validation": {"seed_offset": 100, "lesion_seed": 1},
          "test": {"seed_offset": 1000, "lesion_seed": 2}}
TEST_SEEDS = 10
TEST_LESION_SEED = SPLITS["test"]["lesion_seed"]
TEST_FIRST_SEED = SPLITS["test"]["seed_offset"]


def check_sealed(seed_offset: int | None, seeds: int | None, lesion_seed: int | None,
                 where: str) -> None:
    """Refuse the test split's lesion seed, or training seeds overlapping its seeds (a
    value of None is not checked)."""
    if lesion_seed is not None and int(lesion_seed) == TEST_LESION_SEED:
        raise InputError(f"{where}: got lesion seed {TEST_LESION_SEED}, allowed any other "
                         "(it is the sealed test split's: only `lapjax bench "
                         "sample-efficiency --split test` evaluates on it; development: 0, "
                         "validation: 1)")
    if seed_offset is None or seeds is None:
        return
    first, last = int(seed_offset), int(seed_offset) + int(seeds) - 1
    if first <= TEST_FIRST_SEED + TEST_SEEDS - 1 and last >= TEST_FIRST_SEED:
        raise InputError(f"{where}: got training seeds {first}..{last}, allowed seeds "
                         f"outside {TEST_FIRST_SEED}..{TEST_FIRST_SEED + TEST_SEEDS - 1} (the "
                         "sealed test split's: only `lapjax bench sample-efficiency --split "
                         "test` trains on them)")
