"""iann_mppi_ros.ros.arrays: numpy <-> rosidl numeric sequence fields, without Python loops."""

import array
import time

import numpy as np
import pytest
from iann_mppi_msgs.msg import PredictedTrajectories
from iann_mppi_msgs.srv import PredictBatch

from iann_mppi_ros.ros.arrays import array_to_msg_field, msg_field_to_array


def test_float32_round_trip_keeps_values_and_shape():
    values = np.random.default_rng(0).normal(size=(1500, 8, 4)).astype(np.float32)
    request = PredictBatch.Request()
    shape = array_to_msg_field(request, "ego_futures", values)
    assert shape == (1500, 8, 4)
    assert isinstance(request.ego_futures, array.array) and request.ego_futures.typecode == "f"
    back = msg_field_to_array(request, "ego_futures", shape)
    assert back.dtype == np.float32 and back.shape == values.shape
    np.testing.assert_array_equal(back, values)


def test_read_back_is_a_view_unless_copied():
    msg = PredictedTrajectories()
    array_to_msg_field(msg, "states", np.ones((2, 3, 4), dtype=np.float32))
    view = msg_field_to_array(msg, "states", (2, 3, 4))
    copy = msg_field_to_array(msg, "states", (2, 3, 4), copy=True)
    view[0, 0, 0] = 5.0
    assert msg.states[0] == 5.0
    assert copy[0, 0, 0] == 1.0


def test_element_type_follows_the_field():
    request = PredictBatch.Request()
    # float64 input is cast to the float32 field; a list of ints fills the uint32[] field.
    array_to_msg_field(request, "ego_futures", np.array([0.1, 2.5], dtype=np.float64))
    assert msg_field_to_array(request, "ego_futures").dtype == np.float32
    assert array_to_msg_field(request, "ego_futures_shape", [1500, 8, 4]) == (3,)
    assert request.ego_futures_shape.typecode == "I"
    assert list(request.ego_futures_shape) == [1500, 8, 4]
    response = PredictBatch.Response()
    array_to_msg_field(response, "vehicle_ids", np.array([-1, 7], dtype=np.int64))
    assert list(msg_field_to_array(response, "vehicle_ids")) == [-1, 7]


def test_rejects_values_the_field_cannot_hold():
    request = PredictBatch.Request()
    with pytest.raises(ValueError):
        array_to_msg_field(request, "ego_futures_shape", [-1, 8, 4])
    with pytest.raises(TypeError):
        array_to_msg_field(request, "ego_futures_shape", [1.5])
    with pytest.raises(TypeError):
        array_to_msg_field(request, "step", [1])
    array_to_msg_field(request, "ego_futures", np.zeros(10, dtype=np.float32))
    with pytest.raises(ValueError):
        msg_field_to_array(request, "ego_futures", (3, 4))


def test_empty_arrays():
    request = PredictBatch.Request()
    assert array_to_msg_field(request, "ego_futures", np.zeros((0, 8, 4), np.float32)) == (0, 8, 4)
    assert msg_field_to_array(request, "ego_futures", (0, 8, 4)).shape == (0, 8, 4)
    assert array_to_msg_field(request, "ego_futures_shape", []) == (0,)


def _best_of(fn, repeats=5):
    best = float("inf")
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - start)
    return best


def test_helpers_are_much_faster_than_the_generated_setter():
    values = np.random.default_rng(1).normal(size=(1500, 8, 4)).astype(np.float32)
    request = PredictBatch.Request()

    def with_helpers():
        shape = array_to_msg_field(request, "ego_futures", values)
        msg_field_to_array(request, "ego_futures", shape)

    def with_setter():  # the generated setter checks every element in Python
        request.ego_futures = values.ravel()
        np.asarray(request.ego_futures, dtype=np.float32)

    # Typically ~0.03 ms against several ms; a factor of 5 leaves room for a noisy machine.
    assert _best_of(with_helpers) * 5 < _best_of(with_setter)
