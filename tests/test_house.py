"""House rules of the source tree that a reader meets in every file.

Identifiers spell ``color``, never ``colour``: the libraries the toolkit builds on (trimesh's
``vertex_colors``, pyrender's ``color``, matplotlib) spell it so, and one spelling lets a user guess a
name. Prose in comments and docstrings may stay British; names (Python identifiers, config keys) may not.
"""

from __future__ import annotations

import io
import tokenize
from pathlib import Path

import yaml

from conftest import REPO

#: Folders whose ``.py`` and ``.yaml`` files are checked (the package, its configs, scripts, tests).
CHECKED = ("bagdata", "bagtrain", "conf", "scripts", "tests")
BANNED = "colour"


def _files(suffix: str) -> list[Path]:
    return sorted(p for folder in CHECKED for p in (REPO / folder).rglob(f"*{suffix}"))


def python_names(source: str, banned: str) -> list[tuple[int, str]]:
    """``(line, name)`` of every identifier token (names, attributes, keywords of calls) containing ``banned``."""
    tokens = tokenize.generate_tokens(io.StringIO(source).readline)
    return [(t.start[0], t.string) for t in tokens if t.type == tokenize.NAME and banned in t.string.lower()]


def yaml_keys(source: str, banned: str) -> list[tuple[int, str]]:
    """``(line, key)`` of every mapping key (at any depth) containing ``banned``."""
    found = []
    for document in yaml.compose_all(source, Loader=yaml.SafeLoader):
        stack = [document] if document is not None else []
        while stack:
            node = stack.pop()
            if isinstance(node, yaml.MappingNode):
                for key, value in node.value:
                    if isinstance(key, yaml.ScalarNode) and banned in str(key.value).lower():
                        found.append((key.start_mark.line + 1, str(key.value)))
                    stack += [key, value]
            elif isinstance(node, yaml.SequenceNode):
                stack += node.value
    return sorted(found)


def test_scanners_find_the_banned_spelling():
    """The scanners themselves: names and keys are found with their lines, prose and strings are not."""
    source = 'x = 1\n# a colour\nBODY_COLOUR = "colour"\ndef f(colour=None):\n    return obj.vertex_colours\n'
    assert python_names(source, BANNED) == [(3, "BODY_COLOUR"), (4, "colour"), (5, "vertex_colours")]
    doc = "a: 1  # colour\nrecon:\n  colour: true\nlist:\n  - {face_colour: 1}\nb: colour\n"
    assert yaml_keys(doc, BANNED) == [(3, "colour"), (5, "face_colour")]


def test_identifiers_and_config_keys_spell_color():
    bad = []
    for path in _files(".py"):
        bad += [f"{path.relative_to(REPO)}:{line}: {name}" for line, name in python_names(path.read_text(), BANNED)]
    for path in _files(".yaml"):
        bad += [f"{path.relative_to(REPO)}:{line}: {key}" for line, key in yaml_keys(path.read_text(), BANNED)]
    assert _files(".py") and _files(".yaml")
    assert not bad, "identifiers and config keys spell 'color', not 'colour':\n" + "\n".join(bad)
