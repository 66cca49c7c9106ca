"""Defaults live in one place: every ``_target_`` node of conf/ agrees with the Python signature it builds.

Two checks, both over the whole of conf/:

- keys: every config is composed as ``tests/test_configs.py`` composes them (every primary, every option of
  every group it selects); every key of every ``_target_`` node in it is a parameter of the target it names
  (or the target takes ``**kwargs``);
- values: in every YAML file, every ``_target_`` node the file itself writes is the home of the values it
  writes there; each such value whose parameter has a Python default must EQUAL that default (deep compare;
  lists and tuples, frozen dataclasses and their fields as a mapping compare alike), so ``Cls(required...)``
  is the component the commands build. Values a file takes from elsewhere (``${...}``) and values a primary
  or an option sets over a group's node (``train_cn``'s ``data.require_xyz``, ``render=augmented``'s
  ``cond_augment.probability``) are choices of that config, not defaults; where two homes of one target
  disagree the target has no Python default for that key.
"""

from __future__ import annotations

import dataclasses
import enum
import inspect
from collections.abc import Mapping
from pathlib import Path

import pytest
from hydra.utils import get_object
from omegaconf import DictConfig, ListConfig, OmegaConf

from conftest import CONF, compose
from test_configs import _cases

#: Hydra's own keys in a ``_target_`` node (not arguments of the target).
_HYDRA_KEYS = {"_target_", "_recursive_", "_convert_", "_partial_", "_args_"}
HOMES = sorted(str(p.relative_to(CONF)) for p in CONF.rglob("*.yaml"))


def _targets(node, path: str = ""):
    """Every ``(key path, node)`` of a ``_target_`` node in ``node``, nested ones included (interpolations
    are not followed)."""
    if isinstance(node, DictConfig):
        if "_target_" in node:
            yield path, node
        for key in node:
            yield from _targets(node._get_node(key), f"{path}.{key}" if path else str(key))
    elif isinstance(node, ListConfig):
        for i in range(len(node)):
            yield from _targets(node._get_node(i), f"{path}[{i}]")


def _plain(value):
    """A YAML or Python value in comparable form (tuples as lists, enums as values, dataclasses as mappings)."""
    if isinstance(value, (DictConfig, ListConfig)):
        value = OmegaConf.to_container(value, resolve=False)
    if isinstance(value, enum.Enum):
        return _plain(value.value)
    if isinstance(value, Path):
        return str(value)
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return {f.name: _plain(getattr(value, f.name)) for f in dataclasses.fields(value)}
    if isinstance(value, Mapping):
        return {k: _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    return value


def _parameters(target: str) -> Mapping[str, inspect.Parameter]:
    """The parameters the ``_target_`` ``target`` is called with (a class: its constructor's, without self)."""
    return inspect.signature(get_object(target)).parameters


def _unknown_keys(cfg: DictConfig) -> list[str]:
    """Every key of a ``_target_`` node in ``cfg`` that its target takes no parameter for."""
    found = []
    for path, node in _targets(cfg):
        target = node._get_node("_target_")._value()
        params = _parameters(target)
        if any(p.kind is inspect.Parameter.VAR_KEYWORD for p in params.values()):
            continue
        found += [f"{path or '<root>'}: {target} takes no argument {key!r}"
                  for key in node if key not in _HYDRA_KEYS and key not in params]
    return found


def _wrong_defaults(cfg: DictConfig, where: str = "") -> list[str]:
    """Every value a ``_target_`` node of ``cfg`` writes itself whose parameter's Python default differs."""
    found = []
    for path, node in _targets(cfg):
        target = node._get_node("_target_")._value()
        params = _parameters(target)
        for key in node:
            if key in _HYDRA_KEYS or key not in params or params[key].default is inspect.Parameter.empty:
                continue
            child = node._get_node(key)
            if OmegaConf.is_interpolation(node, key) or OmegaConf.is_missing(node, key):
                continue  # the value's home is elsewhere
            if isinstance(child, DictConfig) and "_target_" in child:
                continue  # a component with a home of its own (checked as a node)
            default, value = _plain(params[key].default), _plain(node[key])
            if default != value:
                found.append(f"{where}{path or '<root>'}: {target}({key}=...) is {params[key].default!r} in "
                             f"Python, {value!r} in conf/")
    return found


@pytest.mark.parametrize("primary,overrides", _cases(), ids=lambda x: x if isinstance(x, str) else ",".join(x))
def test_every_yaml_key_is_a_parameter(primary, overrides):
    found = _unknown_keys(compose(primary, list(overrides)))
    assert not found, f"{len(found)} unknown key(s):\n" + "\n".join(found)


@pytest.mark.parametrize("home", HOMES)
def test_python_defaults_equal_the_yaml(home):
    found = _wrong_defaults(OmegaConf.load(CONF / home), f"{home}: ")
    assert not found, f"{len(found)} default(s) in two places:\n" + "\n".join(found)


def test_two_homes_of_one_target_leave_it_no_default():
    """A key that two homes of one target set to different values has no Python default to disagree with."""
    seen: dict[tuple[str, str], set] = {}
    for home in HOMES:
        for _, node in _targets(OmegaConf.load(CONF / home)):
            target = node._get_node("_target_")._value()
            for key in node:
                if key in _HYDRA_KEYS or OmegaConf.is_interpolation(node, key) or OmegaConf.is_missing(node, key):
                    continue
                value = _plain(node[key])
                if not isinstance(value, (dict, list)):
                    seen.setdefault((target, key), set()).add(repr(value))
    both = [f"{t}({k}=...): {sorted(v)} in conf/, default {_parameters(t)[k].default!r}"
            for (t, k), v in seen.items() if len(v) > 1 and k in _parameters(t)
            and _parameters(t)[k].default is not inspect.Parameter.empty]
    assert not both, "\n".join(both)


def test_the_checks_see_a_wrong_default_and_an_unknown_key():
    """The checks themselves, on a real target: an unknown key, a value off its default, the default itself."""
    target = "bagtrain.recon.visual_hull.VisualHull"
    assert any("no_such_argument" in line for line in
               _unknown_keys(OmegaConf.create({"a": {"_target_": target, "no_such_argument": 1}})))
    name, param = next((n, p) for n, p in _parameters(target).items() if type(p.default) is int)
    assert len(_wrong_defaults(OmegaConf.create({"a": {"_target_": target, name: param.default + 1}}))) == 1
    assert _wrong_defaults(OmegaConf.create({"a": {"_target_": target, name: param.default}})) == []
    assert _wrong_defaults(OmegaConf.create({"x": 3, "a": {"_target_": target, name: "${x}"}})) == []
    assert _plain((1, (2.0, "a"))) == _plain(OmegaConf.create([1, [2.0, "a"]]))
