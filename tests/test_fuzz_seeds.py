"""The fuzz targets (fuzz/targets.py) on their seeds (fuzz/seeds.py, made by the project's writers):
every seed is read without a finding, every target has a seed, and most seeds load cleanly."""
import sys
from pathlib import Path

import pytest

FUZZ = Path(__file__).resolve().parents[1] / "fuzz"
sys.path.insert(0, str(FUZZ))

import seeds as S  # noqa: E402
import targets as T  # noqa: E402


@pytest.fixture(scope="module")
def all_seeds():
    return S.seeds()


def test_every_target_has_seeds(all_seeds):
    assert set(all_seeds) == set(T.TARGETS)
    assert all(len(v) >= 1 for v in all_seeds.values())


@pytest.mark.parametrize("target", sorted(T.TARGETS))
def test_seeds_read_cleanly(all_seeds, target):
    for name, data in all_seeds[target].items():
        d = T.TARGETS[target](data)             # a seed is a valid input: no error at all
        if isinstance(d, dict):                 # a log: inspect read it and map would take it
            assert d["refused"] is None and d["recording"]["readings"] > 0, (name, d)


@pytest.mark.parametrize("target", sorted(T.TARGETS))
def test_cut_and_flipped_seeds_give_only_expected_errors(all_seeds, target):
    # A deterministic mini-mutation pass (the CI smoke run of fuzz/run.py goes much further).
    import random
    rnd = random.Random(17)
    for name, data in all_seeds[target].items():
        for k in range(12):
            b = bytearray(data)
            if k % 3 == 0:
                b = b[: rnd.randrange(len(b) + 1)]
            else:
                for _ in range(rnd.randint(1, 4)):
                    if b:
                        b[rnd.randrange(len(b))] = rnd.randrange(256)
            T.run_one(target, bytes(b))
