"""teeter.base.identity: the one comparison behind every "is this the same run" refusal."""

from __future__ import annotations

from teeter.base.identity import differ, differing
from teeter.data.dataset import GenerateConfig


def test_nested_settings_are_named_dotted_and_sorted() -> None:
    recorded = {"seed": 1, "tower": {"size_sigma": 0.1, "column": 2.0}, "size": 64}
    wanted = {"seed": 2, "tower": {"size_sigma": 0.2, "column": 2.0}, "size": 64}
    assert differing(recorded, wanted) == ["seed", "tower.size_sigma"]
    assert differ(differing(recorded, wanted)) == "seed, tower.size_sigma differ"
    assert differing(wanted, wanted) == []


def test_a_setting_the_record_lacks_counts_as_its_default_at_every_depth() -> None:
    """An older teeter recorded fewer settings: a missing one is its default, not a difference."""
    now = GenerateConfig(mask=True, split="pairs").identity()
    old = {k: v for k, v in now.items() if k != "nudges"}
    old["physics"] = {k: v for k, v in now["physics"].items() if k != "tau"}
    assert differing(old, now, now) == []
    assert differing(old, now) == ["nudges", "physics.tau"]
    assert differing(old, {**now, "nudges": now["nudges"] + 1}, now) == ["nudges"]
