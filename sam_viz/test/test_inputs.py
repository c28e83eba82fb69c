"""sam_viz.inputs: a joint state is taken whole, in model order, or refused saying why."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sam_viz.inputs import WINCH_NAMES, InputError, positions


def test_by_name_in_any_order_other_names_ignored() -> None:
    out = positions(['winch_3', 'x', 'winch_1', 'winch_2'], [3.0, 9.0, 1.0, 2.0], WINCH_NAMES)
    assert out.tolist() == [1.0, 2.0, 3.0]


def test_without_names_in_model_order() -> None:
    assert positions([], [0.7, 0.8, 0.9], WINCH_NAMES).tolist() == [0.7, 0.8, 0.9]


@pytest.mark.parametrize(('names', 'values', 'why'), [
    ([], [0.7, 0.8], '2 positions and no names'),
    (['winch_1', 'winch_2'], [0.7, 0.8], 'missing'),
    (['winch_1', 'winch_1', 'winch_2', 'winch_3'], [0.7, 0.7, 0.8, 0.9], 'repeated'),
    (['winch_1', 'winch_2', 'winch_3'], [0.7, 0.8], '3 names but 2 positions'),
    (['winch_1', 'winch_2', 'winch_3'], [0.7, math.nan, 0.9], 'non-finite'),
    ([], [0.7, 0.8, math.inf], 'non-finite'),
])
def test_refused(names, values, why) -> None:
    with pytest.raises(InputError, match=why):
        positions(names, values, WINCH_NAMES)


def test_returns_floats() -> None:
    out = positions([], [1, 2, 3], WINCH_NAMES)
    assert out.dtype == np.float64
