"""ENU <-> NED lives in gcs_bearing.mavlink.frames and nowhere else."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from gcs_bearing.mavlink.frames import (
    AXIS_MAP,
    AXIS_SIGN,
    FrameError,
    enu_to_ned,
    enu_to_ned_tuple,
    ned_to_enu,
    ned_to_enu_tuple,
)


def test_axes_map_east_north_up_to_north_east_down() -> None:
    east, north, up = np.eye(3)
    np.testing.assert_array_equal(enu_to_ned(east), [0.0, 1.0, 0.0])  # east is NED y
    np.testing.assert_array_equal(enu_to_ned(north), [1.0, 0.0, 0.0])  # north is NED x
    np.testing.assert_array_equal(enu_to_ned(up), [0.0, 0.0, -1.0])  # up is negative down


def test_climbing_in_enu_is_negative_z_in_ned() -> None:
    v = enu_to_ned([0.0, 0.0, 2.5])
    assert v[2] == -2.5


def test_batches_keep_their_shape_and_input_is_untouched() -> None:
    p = np.arange(24, dtype=float).reshape(2, 4, 3)
    before = p.copy()
    q = enu_to_ned(p)
    assert q.shape == p.shape
    np.testing.assert_array_equal(q[..., 0], p[..., 1])
    np.testing.assert_array_equal(q[..., 1], p[..., 0])
    np.testing.assert_array_equal(q[..., 2], -p[..., 2])
    np.testing.assert_array_equal(p, before)


@given(
    arrays(
        float,
        st.tuples(st.integers(0, 5), st.just(3)),
        elements=st.floats(-1e6, 1e6, allow_nan=False),
    )
)
def test_round_trip_is_identity(p: np.ndarray) -> None:
    np.testing.assert_array_equal(ned_to_enu(enu_to_ned(p)), p)
    np.testing.assert_array_equal(enu_to_ned(ned_to_enu(p)), p)


@pytest.mark.parametrize("bad", [1.0, [1.0, 2.0], np.zeros((4, 2))])
def test_non_3_vectors_are_refused_with_their_shape(bad: object) -> None:
    with pytest.raises(FrameError, match="shape"):
        enu_to_ned(bad)  # type: ignore[arg-type]


def test_frame_conversion_is_an_involution() -> None:
    v = np.array([[1.0, 2.0, 3.0], [-4.0, 5.0, -6.0]])
    np.testing.assert_allclose(enu_to_ned(v), [[2.0, 1.0, -3.0], [5.0, -4.0, 6.0]])
    np.testing.assert_allclose(ned_to_enu(enu_to_ned(v)), v)


@given(st.lists(st.floats(-1e6, 1e6, allow_nan=False), min_size=3, max_size=3))
def test_one_vector_as_floats_is_what_the_array_functions_give(v: list[float]) -> None:
    for forward, tuple_forward in ((enu_to_ned, enu_to_ned_tuple), (ned_to_enu, ned_to_enu_tuple)):
        want = forward(v).tolist()
        for given_as in (np.array(v), tuple(v), v):
            got = tuple_forward(given_as)
            assert list(got) == want and all(type(x) is float for x in got)
    # Axis by axis: NED axis k is ENU axis AXIS_MAP[k] times AXIS_SIGN[k], and back.
    ned = enu_to_ned(v)
    assert [AXIS_SIGN[k] * v[AXIS_MAP[k]] for k in range(3)] == ned.tolist()
    assert [AXIS_SIGN[k] * ned[AXIS_MAP[k]] for k in range(3)] == ned_to_enu(ned).tolist()


def test_a_tuple_of_three_rows_is_a_batch_not_one_vector() -> None:
    rows = ((1.0, 2.0, 3.0), (4.0, 5.0, 6.0), (7.0, 8.0, 9.0))
    np.testing.assert_array_equal(enu_to_ned(rows), enu_to_ned(np.array(rows)))
    np.testing.assert_array_equal(ned_to_enu(rows)[1], [5.0, 4.0, -6.0])
