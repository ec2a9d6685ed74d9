"""docs/reference.md's `--set` table is generated (acesel_lab.docs_tables): it must be current,
and hold what the code says."""
from __future__ import annotations

import pytest

from acesel_lab.docs_tables import REFERENCE, SET_BEGIN, SET_END, set_fields_table, with_block
from acesel_ros.cli.common import set_fields


def test_the_reference_holds_the_current_set_table():
    text = REFERENCE.read_text()
    block = text.split(SET_BEGIN + "\n", 1)[1].split(SET_END, 1)[0].rstrip("\n")
    assert block == set_fields_table(), "docs/reference.md is out of date: python -m acesel_lab.docs_tables --write"


def test_the_table_has_a_row_per_set_field_with_its_default_meaning_and_range():
    rows = [r.split(" | ") for r in set_fields_table().splitlines()[2:]]
    assert [r[0].strip("| `") for r in rows] == set_fields()
    by_name = {r[0].strip("| `"): r for r in rows}
    assert by_name["memory_selection"][3] == "one of random, coverage, frames, distinct, attention, attention_edge |"
    assert len(by_name) == 41 and "heads" not in by_name and "sampling.strategy" not in by_name
    assert by_name["fill_share"][1:] == ["`0.3`", by_name["fill_share"][2], "in (0, 1) |"]
    assert by_name["buffer_size"][1] == "`8000000`" and by_name["aug_scale"][1] == "`[0.667, 1.5]`"
    assert by_name["memory_dims"][3] == "in [1, 512] |"
    assert by_name["minutes"][3] == "at least 0 (0 = no time budget) |"
    assert by_name["min_epochs"][3] == "above 0 |" and by_name["lr_max"][3] == "not checked |"
    assert by_name["loss.depth_weight"][2] == "weight of the 3-D loss (metres) where depth is known"
    assert by_name["pose_depth.enabled"][1] == "`false`" and by_name["pose_depth.agree"][3] == "in [1, 64] |"
    assert all(r[2].strip() for r in rows)  # every field has a meaning


def test_with_block_replaces_only_between_the_markers():
    text = f"a\n{SET_BEGIN}\nold\nrows\n{SET_END}\nz\n"
    assert with_block(text, "new") == f"a\n{SET_BEGIN}\nnew\n{SET_END}\nz\n"
    with pytest.raises(ValueError, match="markers"):
        with_block("no markers here", "new")
