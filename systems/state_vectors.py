"""Named discrete state vectors: one `namedview` per LeafSystem, one helper for state outputs.

Every botlab LeafSystem keeps its discrete state in one vector (Drake's ``Linearize`` refuses
more than one group) and describes that vector's layout with a
`pydrake.common.containers.namedview` class, named ``<Part>State`` and defined beside the system
(``StepperState``, ``PidState``, ``EncoderState``, ...). The namedview is the one place the
layout is written down:

- the state is declared from it (`declare_state`: its length, initial values by name);
- outputs that copy fields of the state are declared by field name (`declare_state_output`);
- updates read fields by name, through a view on a list of plain floats:
  ``state = StepperState(context.get_discrete_state_vector().value().tolist())`` and then
  ``state.step_phase``. The ``tolist()`` matters on the hot paths: numpy scalars are slower to
  convert and compare than floats (DEVELOPERS.md, "Numpy scalars cost more than they look").
  They write the new vector in the view's order, ``discrete_state.set_value([...])``. Both use
  the one-group accessors (a system has one vector): pybind converts a `DiscreteStateIndex`
  argument slowly (``set_value(index, values)`` takes about 1.5 times as long);
- index constants that other modules and tests read a logged row with (``DRIVE_PERCENT``,
  ``COMMANDED_STEPS``) are the positions of fields in ``View.get_fields()``, so they cannot
  drift from the layout.

Output calculations on a plant-rate path that read one or two fields use
``vector.GetAtIndex(INDEX)`` with such a constant: one call into Drake per field, cheaper than
building a view.

The firmware's parts are different. ``KalmanState``, ``CascadeState`` and ``LqrState`` are
NamedTuples because they are also the *values* that the pure tick functions
(``kalman_angle_step``, ``cascade_tick``, ``lqr_tick``) take and return, in float32, float or
AutoDiffXd scalars (the stability study differentiates them). An immutable tuple suits a
value: it is built positionally or with ``_make`` / ``_replace``, compared and printed, and it
cannot alias a context's memory. A namedview is a mutable window onto a buffer and suits a
context's vector. So each of those systems describes its vector with a namedview of the same
fields (`state_view_of`), used for declaring the state and its output ports, and its update
reads the whole vector into the NamedTuple (``KalmanState._make(vector.tolist())``): the field
order is one, written once, in the NamedTuple.
"""

from collections.abc import Sequence

import numpy as np
from pydrake.common.containers import namedview
from pydrake.systems.framework import LeafSystem


def state_view_of(value_type: type) -> type:
    """A namedview class with the fields of a NamedTuple, named ``<NamedTuple>Vector``.

    For a state whose values are NamedTuples (the firmware's), so that the system's vector is
    described by a view of exactly the value's fields, in the same order.
    """
    return namedview(f"{value_type.__name__}Vector", value_type._fields)


def declare_state(system, view: type, initial: Sequence | None = None):
    """Declares a system's one discrete state vector, laid out as ``view``.

    Args:
        system: The LeafSystem (or ``LeafSystem_[T]``) being constructed.
        view: The namedview class of the layout.
        initial: The initial values in the view's order (a view instance, a NamedTuple of the
            same fields or a sequence); None for all zero.

    Returns:
        The DiscreteStateIndex of the vector.

    Raises:
        ValueError: ``initial`` does not have one value per field.
    """
    size = len(view.get_fields())
    if initial is None:
        return system.DeclareDiscreteState(size)
    values = np.array(list(initial), dtype=float)
    if values.shape != (size,):
        raise ValueError(f"{view.__name__} has {size} fields, got {values.shape[0]} "
                         f"initial values")
    return system.DeclareDiscreteState(values)


def declare_state_output(system, state_index, view: type, name: str,
                         fields: Sequence[str] | None = None):
    """Declares a vector output port that copies named fields of a discrete state vector.

    The output depends on that state vector only (its ticket is the only prerequisite), so
    Drake computes it once per state change and hands out the cached value in between. A
    single-field output copies with ``GetAtIndex``, the cheapest read; a run of neighbouring
    fields of a double system copies a slice of the vector's array; other picks copy the
    vector and index it.

    Args:
        system: The LeafSystem (or ``LeafSystem_[T]``) being constructed.
        state_index: The DiscreteStateIndex `declare_state` returned.
        view: The namedview class of that vector's layout.
        name: The output port's name.
        fields: The fields to copy, in the output's order; None for the one field ``name``.

    Returns:
        The OutputPort.

    Raises:
        ValueError: A field is not in the view.
    """
    fields = (name,) if fields is None else tuple(fields)
    layout = view.get_fields()
    unknown = [field for field in fields if field not in layout]
    if unknown:
        raise ValueError(f"{view.__name__} has no field {', '.join(unknown)}; "
                         f"its fields are {', '.join(layout)}")
    indices = [layout.index(field) for field in fields]
    # A plain int: pybind converts a DiscreteStateIndex argument slowly.
    group = int(state_index)
    part = slice(indices[0], indices[0] + len(indices))
    if len(indices) == 1:
        (index,) = indices

        def calc(context, output) -> None:
            output.SetAtIndex(0, context.get_discrete_state(group).GetAtIndex(index))
    elif indices == list(range(part.start, part.stop)) and isinstance(system, LeafSystem):
        # A run of fields of a double system: a slice of the vector's own array, no copy of
        # the whole vector (an AutoDiffXd vector has no array to share).
        def calc(context, output) -> None:
            output.set_value(context.get_discrete_state(group).value()[part])
    else:
        def calc(context, output) -> None:
            output.SetFromVector(context.get_discrete_state(group).CopyToVector()[indices])

    return system.DeclareVectorOutputPort(
        name, len(indices), calc,
        prerequisites_of_calc={system.discrete_state_ticket(state_index)})
