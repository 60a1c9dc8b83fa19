"""Loading, dumping and checking configuration dataclasses, and every YAML file botlab reads.

Every part keeps its parameters in a dataclass beside the system that uses it. A whole robot's
configuration is a tree of those dataclasses; it loads from and dumps to YAML with Drake's typed
YAML (`yaml_load_typed` / `yaml_dump_typed`), where a key the schema does not know is an error.

Every YAML file botlab reads goes through `read_yaml` (or `load_config`, which uses it): a
missing file, a syntax error (reported as ``file:line:column``) and a key given twice are
errors that name the file and the flag that gave it.

A dataclass may define ``check(self, path)`` that raises `ConfigError` naming the offending field
by its dotted path (for example ``body.mass_kg``); `check_tree` walks the tree, calls them all,
and refuses any number in it that is not finite (NaN or infinity), wherever it is.
"""


import dataclasses
import math
from pathlib import Path
from typing import Any, TypeVar

import yaml
from pydrake.common.yaml import yaml_dump_typed, yaml_load_typed

T = TypeVar("T")


class ConfigError(ValueError):
    """A configuration value or file that botlab cannot use; the message names the field."""


def field_path(path: str, name: str) -> str:
    """Joins a dataclass's path and one of its field names into a dotted path."""
    return f"{path}.{name}" if path else name


# ------------------------------------------------------------------------------------------
# Numbers: one check for every number of every flag and every YAML leaf.


def require_number(path: str, name: str, value: Any, *, low: float | None = None,
                   high: float | None = None, low_open: bool = False, high_open: bool = False,
                   integer: bool = False) -> None:
    """Raises `ConfigError` unless ``value`` is a finite number in the given range.

    Args:
        path: The dotted path of the dataclass (or "" for a flag).
        name: The field (or the flag, e.g. ``--runs``).
        value: The value.
        low, high: Bounds (None: unbounded).
        low_open, high_open: Whether the bounds themselves are excluded.
        integer: Whether the value must be a whole number.
    """
    where = field_path(path, name)
    where = f"{where} " if where else ""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ConfigError(f"{where}must be a number, got {value!r}")
    if not math.isfinite(value):
        raise ConfigError(f"{where}must be a finite number, got {value!r}")
    if integer and not float(value).is_integer():
        raise ConfigError(f"{where}must be a whole number, got {value!r}")
    below = low is not None and (value <= low if low_open else value < low)
    above = high is not None and (value >= high if high_open else value > high)
    if below or above:
        raise ConfigError(f"{where}must be {_range_text(low, high, low_open, high_open)}, "
                          f"got {value!r}")


def _range_text(low, high, low_open, high_open) -> str:
    if low == 0 and high is None:
        return "a positive number" if low_open else "zero or positive"
    def text(bound: float) -> str:
        return str(int(bound)) if float(bound).is_integer() else f"{bound:g}"

    if None not in (low, high) and not (low_open or high_open):
        return f"in {text(low)} .. {text(high)}"
    parts = []
    if low is not None:
        parts.append(f"{'>' if low_open else '>='} {text(low)}")
    if high is not None:
        parts.append(f"{'<' if high_open else '<='} {text(high)}")
    return " and ".join(parts)


def require_positive(path: str, name: str, value: float) -> None:
    """Raises `ConfigError` unless ``value`` is a finite number above zero."""
    require_number(path, name, value, low=0.0, low_open=True)


def require_non_negative(path: str, name: str, value: float) -> None:
    """Raises `ConfigError` unless ``value`` is a finite number at or above zero."""
    require_number(path, name, value, low=0.0)


def require_choice(path: str, name: str, value: Any, choices) -> None:
    """Raises `ConfigError` unless ``value`` is one of ``choices``, which the message lists."""
    if value not in tuple(choices):
        raise ConfigError(f"{field_path(path, name)} must be one of "
                          f"{', '.join(map(str, choices))}, got {value!r}")


def _require_finite_leaves(path: str, name: str, value: Any) -> None:
    """Refuses NaN and infinity in a leaf (a number, or a list of them, at any depth)."""
    if isinstance(value, float) and not math.isfinite(value):
        raise ConfigError(f"{field_path(path, name)} must be a finite number, got {value!r}")
    if isinstance(value, (list, tuple)):
        for index, item in enumerate(value):
            _require_finite_leaves(path, f"{name}[{index}]", item)


def check_tree(config: Any, path: str = "") -> None:
    """Checks a configuration tree: every number finite, and every dataclass's ``check``.

    Calls ``check(path)`` on a dataclass and every dataclass below it (also inside lists),
    after refusing any NaN or infinity among its numbers.

    Args:
        config: The dataclass instance at the top of the tree.
        path: The dotted path of ``config`` itself ("" at the root).

    Raises:
        ConfigError: A value is out of range; the message names it by its path.
    """
    if not dataclasses.is_dataclass(config):
        return
    for field in dataclasses.fields(config):
        value = getattr(config, field.name)
        if not (dataclasses.is_dataclass(value)
                or (isinstance(value, list) and value and dataclasses.is_dataclass(value[0]))):
            _require_finite_leaves(path, field.name, value)
        _require_finite_drake_leaves(field_path(path, field.name), value)
    own_check = getattr(config, "check", None)
    if own_check is not None:
        own_check(path)
    for field in dataclasses.fields(config):
        value = getattr(config, field.name)
        if dataclasses.is_dataclass(value):
            check_tree(value, field_path(path, field.name))
        elif isinstance(value, list):
            for index, item in enumerate(value):
                check_tree(item, f"{field_path(path, field.name)}[{index}]")


def _require_finite_drake_leaves(path: str, value: Any) -> None:
    """The numbers of a Drake config struct (e.g. SimulatorConfig), which are not dataclasses."""
    for field in getattr(type(value), "__fields__", ()):
        _require_finite_leaves(path, field.name, getattr(value, field.name))


# ------------------------------------------------------------------------------------------
# YAML files.


def _where(filename: str | Path | None, flag: str | None) -> str:
    """How a message names a file: ``--config robot.yaml``, or just the file."""
    name = str(filename) if filename is not None else "<yaml string>"
    return f"{flag} {name}" if flag else name


def read_text_file(filename: str | Path, flag: str | None = None, what: str = "file") -> str:
    """The text of a file a user named, or a `ConfigError` naming the flag and the file.

    Args:
        filename: The file.
        flag: The flag that named it (e.g. ``--commands``), for the message.
        what: What the file is, for the message (e.g. "YAML file", "raw log").
    """
    path = Path(filename)
    where = _where(filename, flag)
    if str(filename) == "":
        raise ConfigError(f"{flag or what}: an empty string is not a file name")
    if not path.exists():
        raise ConfigError(f"{where}: {what} not found")
    if not path.is_file():
        raise ConfigError(f"{where}: not a {what} (it is a directory or a device)")
    try:
        return path.read_text()
    except UnicodeDecodeError as error:
        raise ConfigError(f"{where}: not a text file ({error.reason} at byte "
                          f"{error.start})") from error
    except OSError as error:
        raise ConfigError(f"{where}: cannot read it ({error.strerror})") from error


class _DuplicateKeys:
    """Refuses a mapping key given twice, and accepts Drake's tags (a mix-in of the loaders)."""

    def construct_mapping(self, node, deep=False):
        seen = {}
        for key_node, _ in node.value:
            key = self.construct_object(key_node, deep=True)
            try:
                earlier = seen.get(key)
            except TypeError:  # an unhashable key: let PyYAML report it
                continue
            if earlier is not None:
                mark = key_node.start_mark
                raise yaml.constructor.ConstructorError(
                    None, None, f"the key {key!r} is given twice (first on line "
                                f"{earlier.line + 1})", mark)
            seen[key] = key_node.start_mark
        return super().construct_mapping(node, deep=deep)


def _tagged(loader, tag, node):
    # Drake's variant tags (!Gaussian, ...): a mapping, as yaml_load_typed reads it.
    if isinstance(node, yaml.MappingNode):
        return loader.construct_mapping(node)
    if isinstance(node, yaml.SequenceNode):
        return loader.construct_sequence(node)
    return loader.construct_scalar(node)


class _CheckingLoader(_DuplicateKeys, yaml.SafeLoader):
    """PyYAML's pure-Python safe loader, checking: its error messages are the ones we show."""


# libyaml's parser, about ten times faster (every `load_config` parses first; Dask tasks such as
# `botlab study ekf-noise`'s load their config once per run). Its error messages differ from the
# pure-Python parser's, so a document it refuses is parsed again by `_CheckingLoader` for the
# message.
_FastLoader = (type("_FastLoader", (_DuplicateKeys, yaml.CSafeLoader), {})
               if getattr(yaml, "__with_libyaml__", False) else _CheckingLoader)
for _loader in {_CheckingLoader, _FastLoader}:
    _loader.add_multi_constructor("!", _tagged)


def parse_yaml(text: str, filename: str | Path | None = None, flag: str | None = None) -> Any:
    """Parses YAML text, refusing syntax errors and duplicate keys with ``file:line:column``.

    Returns:
        The untyped data (dicts, lists, numbers, strings); None for an empty document.
    """
    where = _where(filename, flag)
    try:
        return yaml.load(text, Loader=_FastLoader)  # noqa: S506 - a SafeLoader subclass
    except yaml.YAMLError:
        pass
    try:
        return yaml.load(text, Loader=_CheckingLoader)  # noqa: S506 - a SafeLoader subclass
    except yaml.MarkedYAMLError as error:
        mark = error.problem_mark or error.context_mark
        problem = error.problem or error.context or "not valid YAML"
        at = f":{mark.line + 1}:{mark.column + 1}" if mark is not None else ""
        context = (f" ({error.context})" if error.context and error.problem
                   and "twice" not in problem else "")
        raise ConfigError(f"{where}{at}: YAML error: {problem}{context}") from error
    except yaml.YAMLError as error:
        raise ConfigError(f"{where}: YAML error: {error}") from error


def read_yaml(filename: str | Path, flag: str | None = None) -> Any:
    """Reads and parses a YAML file a user named (see `read_text_file` and `parse_yaml`)."""
    return parse_yaml(read_text_file(filename, flag, "YAML file"), filename, flag)


def load_config(schema: type[T], filename: str | Path | None = None, data: str | None = None,
                defaults: T | None = None, flag: str | None = None) -> T:
    """Loads a configuration dataclass from a YAML file or string and checks it.

    Keys that the schema does not know are errors; keys that the YAML leaves out keep the
    defaults (the schema's, or ``defaults``). The YAML is read by `parse_yaml` first, so a
    syntax error or a duplicate key is reported with its line and column.

    Args:
        schema: The dataclass type to load.
        filename: A YAML file; exactly one of ``filename`` and ``data`` is given.
        data: A YAML string.
        defaults: Values for the keys the YAML leaves out.
        flag: The command-line flag that named the file (e.g. ``--config``), for messages.

    Returns:
        The loaded and checked configuration.

    Raises:
        ConfigError: The file is missing or unreadable, the YAML is malformed, a key is unknown
            or given twice, or a value is out of range. The message names the flag, the file
            and the key or field.
    """
    where = _where(filename, flag)
    text = read_text_file(filename, flag, "YAML file") if filename is not None else data
    parsed = parse_yaml(text, filename, flag)
    if parsed is None:
        text = "{}"
    elif not isinstance(parsed, dict):
        raise ConfigError(f"{where}: expected a mapping of keys to values at the top, got "
                          f"{type(parsed).__name__} {parsed!r:.60}")
    try:
        loaded = yaml_load_typed(schema=schema, data=text, defaults=defaults)
    except (AssertionError, RuntimeError, TypeError, ValueError, KeyError) as error:
        raise ConfigError(f"{where}: {error}") from error
    try:
        check_tree(loaded)
    except ConfigError as error:
        if filename is None and flag is None:
            raise
        raise ConfigError(f"{where}: {error}") from error
    return loaded


def dump_config(config: Any, filename: str | Path | None = None) -> str:
    """Writes a configuration dataclass as YAML (to ``filename`` if given) and returns the text.

    Every leaf is written, an optional one that is unset as ``null`` (Drake's
    `yaml_dump_typed` leaves those out), so the file shows the whole tree and loads back
    to the same configuration.
    """
    text = yaml_dump_typed(config)
    missing = _unset_optionals(config)
    if missing:
        text = _with_nulls(text, missing, config)
    if filename is not None:
        Path(filename).write_text(text)
    return text


def _unset_optionals(config: Any, path: tuple = ()) -> list[tuple]:
    """The paths (tuples of field names) of the fields of a tree whose value is None."""
    found = []
    if not dataclasses.is_dataclass(config):
        return found
    for field in dataclasses.fields(config):
        value = getattr(config, field.name)
        if value is None:
            found.append((*path, field.name))
        elif dataclasses.is_dataclass(value):
            found += _unset_optionals(value, (*path, field.name))
    return found


def _with_nulls(text: str, missing: list[tuple], config: Any) -> str:
    """Adds ``key: null`` for each path in ``missing`` to Drake's block-style dump."""
    data = yaml.safe_load(text) or {}
    for path in missing:
        node = data
        for name in path[:-1]:
            node = node.setdefault(name, {}) if isinstance(node, dict) else None
            if node is None:
                break
        if isinstance(node, dict):
            node.setdefault(path[-1], None)
    return yaml.dump(_in_field_order(data, config), Dumper=_TreeDumper, sort_keys=False,
                     default_flow_style=False, width=100)


class _TreeDumper(yaml.SafeDumper):
    """Block mappings, and lists of plain values on one line, as Drake's dump writes them."""

    def represent_list(self, data):
        flow = all(not isinstance(item, (dict, list)) for item in data)
        return self.represent_sequence("tag:yaml.org,2002:seq", data, flow_style=flow)


_TreeDumper.add_representer(list, _TreeDumper.represent_list)


def _in_field_order(data, config):
    """``data`` (a dumped tree) with every mapping's keys in its dataclass's field order."""
    if not (dataclasses.is_dataclass(config) and isinstance(data, dict)):
        return data
    return {field.name: _in_field_order(data[field.name], getattr(config, field.name))
            for field in dataclasses.fields(config) if field.name in data}
