"""Every graphdiff-* command's parser: named as its console script, and every option says in --help what it does."""

import importlib
from importlib.metadata import entry_points

import pytest

SCRIPTS = sorted(
    (ep.name, ep.value.split(":")[0])
    for ep in entry_points(group="console_scripts")
    if ep.value.startswith("lerobot_graphdiff.scripts.")
)
# graphdiff-train hands its arguments to lerobot-train's own parser (draccus), which documents them.
OWN_PARSERS = [(name, module) for name, module in SCRIPTS if name != "graphdiff-train"]


def test_the_console_scripts_are_installed():
    assert {name for name, _ in SCRIPTS} >= {"graphdiff-main", "graphdiff-train", "graphdiff-compare"}


@pytest.mark.parametrize(("name", "module"), OWN_PARSERS, ids=[name for name, _ in OWN_PARSERS])
def test_every_option_has_help(name, module):
    parser = importlib.import_module(module).build_parser()
    assert parser.prog == name
    undocumented = [action.option_strings or action.dest for action in parser._actions if not action.help]
    assert undocumented == []
