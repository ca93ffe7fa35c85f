"""The README says what the code does: its parameter table is what ``autopilot --list-params``
prints, row for row."""

from pathlib import Path

from autopilot.process import param_table, params_markdown
from autopilot.airframe import load_airframe

README = Path(__file__).resolve().parent.parent / "README.md"


def test_the_readme_parameter_table_is_what_list_params_prints():
    printed = params_markdown(param_table(load_airframe("ground"), 1)).splitlines()
    lines = README.read_text().splitlines()
    start = lines.index(printed[0])
    assert lines[start:start + len(printed)] == printed
    assert not lines[start + len(printed)].startswith("|")  # and nothing more
