"""The state-vector conventions: namedview layouts, declare_state and declare_state_output."""

from typing import Any, NamedTuple

import numpy as np
import pytest
from pydrake.autodiffutils import AutoDiffXd
from pydrake.common.containers import namedview
from pydrake.systems.framework import LeafSystem, LeafSystem_

from botlab.systems.arm.joints.pid import (
    D_TERM,
    DRIVE_PERCENT,
    I_TERM,
    INTEGRAL_DEG_S,
    JOINT_TORQUE_NM,
    LAST_ERROR_DEG,
    P_TERM,
    JointPid,
    PidConfig,
    PidState,
    QuadratureEncoderConfig,
)
from botlab.systems.arm.joints.servo import PULSE_WIDTH_US, HobbyServo, ServoState, sg90
from botlab.systems.arm.joints.stepper import (
    COMMANDED_STEPS,
    STEP_PHASE,
    STEPPING_RATE,
    BaseStepper,
    StepperConfig,
    StepperState,
)
from botlab.systems.state_vectors import declare_state, declare_state_output, state_view_of
from botlab.systems.tumbler.encoders import EncoderConfig, EncoderState, WheelEncoders
from botlab.systems.tumbler.firmware.balance_cascade import (
    BalanceCascade,
    CascadeGains,
    CascadeState,
    CascadeStateVector,
)
from botlab.systems.tumbler.firmware.kalman_filter import (
    KalmanConfig,
    KalmanFilter,
    KalmanState,
    KalmanStateVector,
    initial_kalman_state,
)
from botlab.systems.tumbler.firmware.timing import FirmwareTiming

Layout = namedview("Layout", ("a", "b", "c", "d"))


def picker(T=float):
    """A system with a 4-field state and outputs that pick one field, a run, and a scatter."""
    system = LeafSystem_[T]()
    index = declare_state(system, Layout, (1.0, 2.0, 3.0, 4.0))
    declare_state_output(system, index, Layout, "c")
    declare_state_output(system, index, Layout, "run", ("b", "c", "d"))
    declare_state_output(system, index, Layout, "scatter", ("d", "a"))
    return system


def test_outputs_copy_the_named_fields_and_follow_the_state():
    system = picker()
    context = system.CreateDefaultContext()
    assert context.get_discrete_state_vector().CopyToVector().tolist() == [1.0, 2.0, 3.0, 4.0]

    def outputs():
        return {name: system.GetOutputPort(name).Eval(context).tolist()
                for name in ("c", "run", "scatter")}

    assert outputs() == {"c": [3.0], "run": [2.0, 3.0, 4.0], "scatter": [4.0, 1.0]}
    # The cached values are dropped when the state changes.
    context.SetDiscreteState([10.0, 20.0, 30.0, 40.0])
    assert outputs() == {"c": [30.0], "run": [20.0, 30.0, 40.0], "scatter": [40.0, 10.0]}


def test_outputs_of_an_autodiff_system_carry_the_derivatives():
    system = picker(AutoDiffXd)
    context = system.CreateDefaultContext()
    values = [AutoDiffXd(float(k), np.eye(4)[k]) for k in range(4)]
    context.SetDiscreteState(np.array(values, dtype=object))
    for name, picked in (("c", [2]), ("run", [1, 2, 3]), ("scatter", [3, 0])):
        out = system.GetOutputPort(name).Eval(context)
        assert [v.value() for v in out] == [float(k) for k in picked]
        np.testing.assert_array_equal(np.array([v.derivatives() for v in out]),
                                      np.eye(4)[picked])


def test_wrong_fields_and_sizes_are_refused_with_the_layout_named():
    system = LeafSystem()
    with pytest.raises(ValueError, match="Layout has 4 fields, got 3 initial values"):
        declare_state(system, Layout, (1.0, 2.0, 3.0))
    index = declare_state(system, Layout)
    with pytest.raises(ValueError, match="Layout has no field e; its fields are a, b, c, d"):
        declare_state_output(system, index, Layout, "e")


def test_a_value_type_and_its_vector_share_the_fields():
    class Pair(NamedTuple):
        left: Any
        right: Any

    view = state_view_of(Pair)
    assert view.__name__ == "PairVector" and view.get_fields() == ("left", "right")
    assert KalmanStateVector.get_fields() == KalmanState._fields
    assert CascadeStateVector.get_fields() == CascadeState._fields


def state_size(system) -> int:
    return system.CreateDefaultContext().get_discrete_state_vector().size()


def test_each_system_s_state_is_the_size_of_its_layout():
    timing = FirmwareTiming()
    assert state_size(KalmanFilter(KalmanConfig(), timing)) == len(KalmanState._fields)
    assert state_size(BalanceCascade(CascadeGains(), timing)) == len(CascadeState._fields)
    assert state_size(WheelEncoders(EncoderConfig(), timing)) == len(EncoderState.get_fields())
    assert state_size(BaseStepper(StepperConfig())) == len(StepperState.get_fields())
    assert state_size(JointPid(PidConfig(), QuadratureEncoderConfig())) == len(
        PidState.get_fields())
    assert state_size(HobbyServo(sg90())) == len(ServoState.get_fields())
    # The filter starts where initial_kalman_state says, field by field.
    context = KalmanFilter(KalmanConfig(), timing).CreateDefaultContext()
    state = KalmanStateVector(context.get_discrete_state_vector().CopyToVector().tolist())
    assert tuple(state) == tuple(initial_kalman_state(KalmanConfig()))


def test_index_constants_are_the_positions_of_their_fields():
    stepper = StepperState.get_fields()
    assert (COMMANDED_STEPS, STEP_PHASE, STEPPING_RATE) == tuple(
        stepper.index(name) for name in ("commanded_steps", "step_phase", "stepping_rate"))
    pid = PidState.get_fields()
    constants = (INTEGRAL_DEG_S, LAST_ERROR_DEG, P_TERM, I_TERM, D_TERM, DRIVE_PERCENT,
                 JOINT_TORQUE_NM)
    assert constants == tuple(pid.index(name) for name in (
        "integral_deg_s", "last_error_deg", "p_term", "i_term", "d_term", "drive_percent",
        "joint_torque_nm"))
    assert PULSE_WIDTH_US == ServoState.get_fields().index("pulse_width_us")
