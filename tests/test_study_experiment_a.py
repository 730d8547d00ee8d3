"""``make study-a`` (benchmarks/study_experiment_a.py) names config keys by hand: every one of
its one-knob variants must still be a key of the config, with a value the config accepts (a
renamed key broke the study once without any test noticing)."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))

import study_experiment_a as sa  # noqa: E402

from vismem.config import load_config  # noqa: E402


@pytest.mark.parametrize("label,method,overrides", sa.SENSITIVITY)
def test_every_variant_of_the_study_is_a_valid_config(label, method, overrides):
    cfg = sa._with(load_config(sa.CONFIG), overrides)
    for where, kv in overrides.items():
        obj = cfg
        for part in where.split("."):
            obj = getattr(obj, part)
        for key, value in kv.items():
            assert getattr(obj, key) == value, (label, where, key)
        if hasattr(obj, "validate"):
            obj.validate(where)
