"""The measured state out of a sensor_msgs/JointState's names and positions: checked, in model order.

Plain Python (lists in, numpy out) so that the rules are tested without ROS. A message is taken
only whole: every expected joint once (by name, in any order, other names ignored; or no names
and exactly as many positions, in model order), every position finite. Anything else raises
:class:`InputError` saying what was wrong, and the caller keeps its last good state.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

#: the winches in ``winch/joint_states`` (sam-winch-driver's names, node ids of sam.yaml)
WINCH_NAMES = ('winch_1', 'winch_2', 'winch_3')


class InputError(ValueError):
    """A joint state that is not taken (wrong names or length, non-finite positions)."""


def positions(names: Sequence[str], values: Sequence[float], expected: Sequence[str]) -> np.ndarray:
    """The positions of the ``expected`` joints, in that order, from one JointState's ``name`` and
    ``position`` (module docstring)."""
    names, n = list(names), len(expected)
    if names:
        if len(names) != len(values):
            msg = f'{len(names)} names but {len(values)} positions'
            raise InputError(msg)
        missing = [e for e in expected if names.count(e) != 1]
        if missing:
            msg = f'joints {missing} missing or repeated in {names}'
            raise InputError(msg)
        out = np.array([values[names.index(e)] for e in expected], dtype=float)
    else:
        if len(values) != n:
            msg = f'{len(values)} positions and no names, expected {n} ({", ".join(expected)})'
            raise InputError(msg)
        out = np.array(values, dtype=float)
    if not np.isfinite(out).all():
        msg = f'non-finite positions {out.tolist()}'
        raise InputError(msg)
    return out
