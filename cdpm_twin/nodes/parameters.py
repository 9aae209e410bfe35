"""The nodes' parameters, declared from one table each: name -> (default, description, bounds).

The one way every node of the package declares its parameters: `declare_table` declares
every entry with a descriptor (read-only unless named in `runtime`; bounds are (min, max) of a
number, the allowed strings, or None) and returns the values, stopping start-up
(StartupError naming the key) on a bad or unknown key; `check_unknown_overrides` is the one
unknown-key policy for shared parameter files; `file_parameters` reads what a parameter file
gives one node, matched as rcl matches it. The rules and why: doc/design.md §14.1.
"""
from __future__ import annotations

import math
import os
import re
import sys

from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor
from rclpy.exceptions import ParameterException
from rclpy.parameter import Parameter

from ..model.manipulator import (Manipulator, ManipulatorFileError, load_manipulator,
                                 package_share_path)


# keys rclpy itself declares on every node
class StartupError(Exception):
    """A parameter that stops start-up; the message names the key (node_runner: exit 2)."""


ALWAYS_KNOWN = frozenset({'use_sim_time', 'start_type_description_service'})
# ros2 launch writes a node's own <param> entries to a temporary file keyed /** (launch_ros)
LAUNCH_PARAMS_PREFIX = 'launch_params_'
_process_arguments: list[str] | None = None


def set_process_arguments(argv) -> None:
    """The arguments rclpy.init was given (None: sys.argv); their --params-file files are
    read to tell a node's own sections from shared ones."""
    global _process_arguments
    _process_arguments = None if argv is None else list(argv)


def params_files(argv) -> list[str]:
    """The files of every `--params-file FILE` inside `--ros-args` blocks of `argv`."""
    files, in_ros_args, argv = [], False, list(argv)
    for k, arg in enumerate(argv):
        if arg == '--ros-args':
            in_ros_args = True
        elif arg == '--':
            in_ros_args = False
        elif in_ros_args and arg == '--params-file' and k + 1 < len(argv):
            files.append(argv[k + 1])
    return files


def section_matches(section: str, fully_qualified_name: str) -> bool:
    """Whether a parameter file's section key (a node name, `*` one token, `/**` any number
    of tokens, as rcl matches them) applies to the node `fully_qualified_name`."""
    tokens = section.strip('/').split('/')
    pattern = ''.join('(?:/[^/]+)*' if token == '**'
                      else '/' + re.escape(token).replace(r'\*', '[^/]*')
                      for token in tokens)
    return re.fullmatch(pattern, fully_qualified_name) is not None


def is_shared_section(section: str) -> bool:
    """A section whose last token is a wildcard (`/**`, `/ns1/*`) names no node: shared."""
    return '*' in section.strip('/').split('/')[-1]


def override_sources(node, argv=None) -> dict[str, set]:
    """key -> {'own', 'shared'}: the kinds of the matching --params-file sections that set it."""
    import yaml
    argv = (_process_arguments if _process_arguments is not None else sys.argv) \
        if argv is None else argv
    fqn = node.get_fully_qualified_name()
    sources: dict[str, set] = {}
    for path in params_files(argv):
        try:
            with open(path, encoding='utf-8') as handle:
                document = yaml.safe_load(handle) or {}
        except (OSError, yaml.YAMLError):
            continue      # rcl read it already (or refused it): nothing more to learn here
        if not isinstance(document, dict):
            continue
        own_file = os.path.basename(path).startswith(LAUNCH_PARAMS_PREFIX)
        for section, body in document.items():
            if not isinstance(section, str) or not section_matches(section, fqn):
                continue
            keys = (body or {}).get('ros__parameters') if isinstance(body, dict) else None
            kind = 'shared' if is_shared_section(section) and not own_file else 'own'
            for key in _flat_keys(keys if isinstance(keys, dict) else {}):
                sources.setdefault(key, set()).add(kind)
    return sources


def _flat_keys(tree: dict, prefix: str = '') -> list[str]:
    """Parameter names of a ros__parameters mapping (nested mappings: dotted names)."""
    out = []
    for key, value in tree.items():
        name = f'{prefix}{key}'
        out += _flat_keys(value, name + '.') if isinstance(value, dict) else [name]
    return out


def check_unknown_overrides(node, known, argv=None) -> list[str]:
    """StartupError naming the first key not in `known` that was meant for this node (module
    docstring); the keys that came only from shared sections are ignored, with one info
    line. Returns the ignored keys."""
    overrides = getattr(node, '_parameter_overrides', {})
    unknown = sorted(set(overrides) - set(known) - ALWAYS_KNOWN)
    if not unknown:
        return []
    sources = override_sources(node, argv)
    meant = [key for key in unknown if sources.get(key, {'own'}) != {'shared'}]
    if meant:
        raise StartupError(f"parameter '{meant[0]}': unknown (a typo?); known: "
                           + ', '.join(k for k in known if k not in ALWAYS_KNOWN))
    node.get_logger().info(
        f'ignored {len(unknown)} key(s) of a shared (wildcard) parameter section, not '
        f'parameters of this node: {", ".join(unknown)}')
    return unknown


def file_parameters(path, fully_qualified_name: str) -> dict:
    """The `ros__parameters` that the file `path` gives the node `fully_qualified_name`
    (`/safety_monitor`, `/ns1/recorder`): every matching section, merged in file order as
    rcl merges them; nested mappings as dotted names. OSError, or ValueError naming the file
    when it is not a parameter file."""
    import yaml
    with open(path, encoding='utf-8') as handle:
        try:
            document = yaml.safe_load(handle) or {}
        except yaml.YAMLError as error:
            raise ValueError(f'{path}: not valid YAML: {error}') from None
    if not isinstance(document, dict):
        raise ValueError(f'{path}: expected `<node>: ros__parameters: ...`')
    values = {}
    for section, body in document.items():
        if not isinstance(section, str) or not section_matches(section, fully_qualified_name):
            continue
        keys = body.get('ros__parameters') if isinstance(body, dict) else None
        if not isinstance(keys, dict):
            raise ValueError(f'{path}: section {section!r}: expected `ros__parameters:`')
        values.update(_flat_items(keys))
    return values


def _flat_items(tree: dict, prefix: str = '') -> dict:
    """name -> value of a ros__parameters mapping (nested mappings: dotted names)."""
    out = {}
    for key, value in tree.items():
        name = f'{prefix}{key}'
        out.update(_flat_items(value, name + '.') if isinstance(value, dict) else {name: value})
    return out


def declare_table(node, table: dict, runtime=frozenset(), also_known=(),
                  check_unknown: bool = True) -> dict:
    """Declare every parameter of `table` on `node`; name -> value. `also_known`: keys the
    node declares itself (not refused as unknown); check_unknown false: the node's first
    table checked them already (with this table's keys in its also_known)."""
    overrides = getattr(node, '_parameter_overrides', {})
    if check_unknown:
        check_unknown_overrides(node, [*table, *also_known])
    values = {}
    for name, (default, description, bounds) in table.items():
        descriptor = ParameterDescriptor(description=description,
                                         read_only=name not in runtime)
        if isinstance(default, float):
            given = overrides[name].value if name in overrides else default
            if isinstance(given, float) and not math.isfinite(given):
                raise StartupError(f"parameter '{name}': must be finite, got {given}")
            if isinstance(given, int) and not isinstance(given, bool):
                raise StartupError(f"parameter '{name}': expected a floating-point "
                                   f'number, got the integer {given} (write {given}.0)')
            descriptor.floating_point_range = [FloatingPointRange(
                from_value=bounds[0], to_value=bounds[1], step=0.0)]
        elif isinstance(default, int) and not isinstance(default, (bool, Parameter.Type)) \
                and bounds is not None:
            descriptor.integer_range = [IntegerRange(from_value=bounds[0],
                                                     to_value=bounds[1], step=1)]
        elif isinstance(default, str) and bounds is not None:
            descriptor.additional_constraints = 'one of: ' + ', '.join(bounds)
        try:
            values[name] = node.declare_parameter(name, default, descriptor).value
        except ParameterException as error:
            raise StartupError(f"parameter '{name}': {error}") from None
        if isinstance(default, str) and bounds is not None and values[name] not in bounds:
            raise StartupError(f"parameter '{name}': must be one of {', '.join(bounds)}, "
                               f'got {values[name]!r}')
    return values


def manipulator_parameter(path: str) -> tuple[str, Manipulator]:
    """The manipulator of the parameter 'manipulator_file' ('' = the thesis's, installed in
    share/params): (the file's path, the manipulator); a bad file stops start-up naming the
    key."""
    path = path or package_share_path('params', 'thesis_manipulator.yaml')
    try:
        return path, load_manipulator(path)
    except ManipulatorFileError as error:
        raise StartupError(f"parameter 'manipulator_file': {error}") from None


def frame_id_parameter(frame_id: str) -> str:
    """The parameter 'frame_id', which must not be empty (start-up stops naming it)."""
    if not frame_id:
        raise StartupError("parameter 'frame_id': must not be empty")
    return frame_id
