"""The run and study figures say what happened: ticks at the limit, pushes, noise, overlaps."""

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from botlab.diagrams.tumbler.outputs.figures import plot_pwm, plot_run, plot_yaw  # noqa: E402
from botlab.diagrams.tumbler.studies.figures import envelope_figure  # noqa: E402


def quiet_table(ticks: int = 400) -> dict:
    t = np.arange(ticks) * 0.005
    zeros = np.zeros(ticks)
    return {"t": t, "pitch_deg": zeros + 0.1, "pitch_est_deg": zeros, "q_bias_dps": zeros,
            "pwm_left": zeros + 10.0, "pwm_right": zeros + 10.0, "x_m": zeros, "y_m": zeros,
            "forward_speed_m_s": zeros, "yaw_deg": np.full(ticks, 1e-16)}


def legend_texts(axis) -> list[str]:
    return [text.get_text() for text in axis.get_legend().get_texts()]


def test_one_tick_at_the_limit_is_counted_not_rounded_to_zero():
    table = quiet_table()
    table["pwm_left"][100] = 255.0
    _, axis = plt.subplots()
    plot_pwm(table, axis)
    texts = legend_texts(axis)
    print(texts)
    assert any("1 tick (0.25 % of the run)" in text for text in texts)
    assert not any("0.0 %" in text for text in texts)
    # The legend sits above the +255 line: the axis reaches well above the limit.
    assert axis.get_ylim()[1] > 1.5 * 255
    plt.close("all")


def test_yaw_noise_is_drawn_flat_and_pushes_are_marked(tmp_path):
    table = quiet_table()
    _, axis = plt.subplots()
    plot_yaw(table, axis=axis)
    low, high = axis.get_ylim()
    assert high - low >= 2.0  # not a 1e-16 deg wide window on noise
    plt.close("all")
    paths = plot_run(table, tmp_path, pushes=[(1.0, 0.1, 2.0)])
    assert [p.name for p in paths] == ["pitch.png", "pwm.png", "motion.png"]
    figure = plt.figure()
    axes = figure.subplots(3, 1)
    from botlab.diagrams.tumbler.outputs.figures import mark_pushes

    mark_pushes(axes, [(1.0, 0.1, 2.0)])
    spans = [patch for axis in axes for patch in axis.patches]
    assert len(spans) == 3 and spans[0].get_label() == "push 2 N"
    plt.close("all")


def test_the_envelope_shows_forward_beside_an_identical_backward_line():
    rows = [{"study": "height_direction", "height_m": h, "direction_deg": d, "tilt_deg": 0.0,
             "max_recovered_impulse_n_s": 1.0 + h, "lower_bound_only": False}
            for h in (0.02, 0.06) for d in (0.0, 180.0)]
    rows += [{"study": "tilt", "height_m": 0.04, "direction_deg": d, "tilt_deg": t,
              "max_recovered_impulse_n_s": 1.0, "lower_bound_only": False}
             for t in (-5.0, 5.0) for d in (0.0, 180.0)]
    figure = envelope_figure(rows)
    lines = {line.get_label(): line for line in figure.axes[0].get_lines()}
    forward, backward = lines["push forward"], lines["push backward"]
    # The same numbers, yet both visible: forward wide and pale under the thin dashes.
    assert forward.get_linewidth() > 2 * backward.get_linewidth()
    assert forward.get_zorder() < backward.get_zorder()
    assert backward.get_linestyle() == "--"
    plt.close(figure)
