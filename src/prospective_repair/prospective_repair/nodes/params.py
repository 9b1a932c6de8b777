"""Node parameters: typed, documented, validated declarations, and ``--help`` from them.

Every node declares its parameters as a list of ``Param``; ``declare_params`` gives each a
descriptor and checks values with the core's ``check_value`` (at start and when set at run
time), and ``handle_cli`` prints the same list as the node's ``--help``.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
import sys
from typing import Any, TYPE_CHECKING

from rcl_interfaces.msg import ParameterDescriptor, SetParametersResult
import rclpy
from rclpy.exceptions import InvalidParameterTypeException, InvalidParameterValueException

from ..core import paths
from ..core.config import check_value, ConfigError, from_mapping, LearningConfig
from ..core.config import load_learning_config

if TYPE_CHECKING:
    from collections.abc import Callable

    from rclpy.node import Node
    from rclpy.parameter import Parameter

_TYPE_NAMES = {bool: 'true or false', int: 'an integer', float: 'a number', str: 'a string'}


@dataclass(frozen=True)
class Param:
    """A node parameter: typed default, what it means, its range, whether it may change."""

    name: str
    default: bool | int | float | str
    doc: str
    lo: float | None = None
    hi: float | None = None
    read_only: bool = True
    as_text: bool = False  # a string parameter that also takes a number (-p cpus:=0)

    @property
    def kind(self) -> type:
        return type(self.default)

    def constraints(self) -> str:
        out = _TYPE_NAMES[self.kind]
        if self.lo is not None or self.hi is not None:
            lo = '-inf' if self.lo is None else self.lo
            hi = 'inf' if self.hi is None else self.hi
            out += f' in [{lo}, {hi}]'
        if self.read_only:
            out += '; read-only after start'
        return out

    def check(self, value: Any) -> Any:
        if self.as_text and isinstance(value, int) and not isinstance(value, bool):
            value = str(value)
        return check_value(f'parameter {self.name}', value, self.kind,
                           {'lo': self.lo, 'hi': self.hi})


def declare_params(node: Node, params: list[Param]) -> dict[str, Any]:
    """Declare every parameter with a typed default and a descriptor; read and validate them.

    Numbers are declared with dynamic typing, so ``1`` and ``1.0`` both work from YAML; the
    value is then checked by the core's ``check_value``. Raises ConfigError naming the
    parameter. Afterwards, changes at run time go through ``on_set`` (validated the same way)
    and read-only parameters are refused by rclpy.
    """
    values = {}
    for prm in params:
        desc = ParameterDescriptor(name=prm.name, description=prm.doc,
                                   additional_constraints=prm.constraints(),
                                   read_only=prm.read_only,
                                   dynamic_typing=prm.kind in (int, float) or prm.as_text)
        try:
            value = node.declare_parameter(prm.name, prm.default, desc).value
        except InvalidParameterTypeException as exc:
            raise ConfigError(f'parameter {prm.name}: expected {_TYPE_NAMES[prm.kind]} '
                              f'({exc})') from None
        except InvalidParameterValueException as exc:
            raise ConfigError(f'parameter {prm.name}: {exc}') from None
        values[prm.name] = prm.check(value)
    by_name = {p.name: p for p in params}

    def on_set(changed: list[Parameter]) -> SetParametersResult:
        for p in changed:
            spec = by_name.get(p.name)
            if spec is None:
                continue
            try:
                spec.check(p.value)
            except ConfigError as exc:
                node.get_logger().warning(f'refused: {exc}')
                return SetParametersResult(successful=False, reason=str(exc))
        return SetParametersResult(successful=True)

    node.add_on_set_parameters_callback(on_set)
    return values


LEARNING_CONFIG_PARAM = Param(
    'learning_config', '',
    'learning parameters file (config/learning.yaml layout) that sets the defaults of the '
    'world.*, q_learning.* and repair.* parameters; empty = the shipped config/learning.yaml')


def learning_params(base: LearningConfig, sections: tuple[str, ...]) -> list[Param]:
    """One parameter per field of the given LearningConfig sections, named ``section.field``,
    with the field's doc and range, defaulting to ``base``'s value."""
    out = []
    for sec in sections:
        sub = getattr(base, sec)
        for f in dataclasses.fields(sub):
            out.append(Param(f'{sec}.{f.name}', getattr(sub, f.name), f.metadata.get('doc', ''),
                             f.metadata.get('lo'), f.metadata.get('hi')))
    return out


def load_base_learning_config(path: str) -> LearningConfig:
    return load_learning_config(path or paths.default_learning_config())


def declare_learning_config(node: Node, sections: tuple[str, ...]) -> LearningConfig:
    """``learning_config`` names the base file; each field of ``sections`` is a parameter that
    overrides it. Returns the validated LearningConfig; raises ConfigError."""
    base_path = declare_params(node, [LEARNING_CONFIG_PARAM])['learning_config']
    base = load_base_learning_config(base_path)
    values = declare_params(node, learning_params(base, sections))
    data = dataclasses.asdict(base)
    for name, v in values.items():
        sec, key = name.split('.', 1)
        data[sec][key] = v
    return from_mapping(LearningConfig, data, 'parameters')


def help_text(prog: str, description: str, params: list[Param]) -> str:
    """``--help`` output: usage and a table of the node's parameters."""
    lines = [f'usage: {prog} [--help] [--ros-args --params-file FILE -p NAME:=VALUE ...]', '',
             description, '', 'parameters (set with -p NAME:=VALUE or a params file):']
    width = max(len(p.name) for p in params)
    for p in params:
        default = repr(p.default) if isinstance(p.default, str) else str(p.default).lower() \
            if isinstance(p.default, bool) else str(p.default)
        lines.append(f'  {p.name:<{width}}  {default:<10} {p.doc} ({p.constraints()})')
    return '\n'.join(lines)


def handle_cli(args: list[str] | None, prog: str, description: str,
               params_fn: Callable[[], list[Param]]) -> int | None:
    """Non-ROS command-line arguments: ``--help`` prints the parameters and returns 0; anything
    else unknown returns 2. None means: go on and start the node."""
    argv = sys.argv if args is None else list(args)
    rest = rclpy.utilities.remove_ros_args(argv)[1:]
    if any(a in ('-h', '--help') for a in rest):
        print(help_text(prog, description, params_fn()))
        return 0
    if rest:
        print(f'{prog}: error: unknown argument {rest[0]!r} (node parameters go after '
              f'--ros-args, e.g. --ros-args -p seed:=3; see --help)', file=sys.stderr)
        return 2
    return None
