"""The analysis notebooks run top to bottom, in their quick mode, and write their figures."""

from pathlib import Path

import nbformat
import pytest
from nbclient import NotebookClient

NOTEBOOKS = Path(__file__).resolve().parents[1] / "notebooks"
# Each notebook and the figures it must write (BOTLAB_FIGURES). Add a notebook here to have
# the suite run it.
NOTEBOOK_FIGURES = {
    "01_balancing.ipynb": ("01_release.png", "01_release_first_250ms.png", "01_drive.png",
                           "01_presets_push.png"),
    "02_kalman.ipynb": ("02_estimates.png", "02_qr_tradeoff.png", "02_qr_examples.png",
                        "02_missing_dt_offline.png", "02_missing_dt_closed_loop.png"),
    "03_stability.ipynb": ("03_eigenvalues.png", "03_kp_locus.png", "03_region_balance.png",
                           "03_region_speed.png", "03_region_check.png", "03_open_loop.png"),
    "04_tuning.ipynb": ("04_zn_ultimate.png", "04_recipe_path.png", "04_compare_step.png",
                        "04_compare_step_first_600ms.png", "04_compare_push.png",
                        "04_eigenvalues.png"),
    "05_arm.ipynb": ("05_arm_workspace.png", "05_ik_methods.png", "05_shoulder_step.png",
                     "05_pick_servo_joints.png", "05_pick_pid_joints.png",
                     "05_pick_servo_path.png", "05_pick_pid_path.png", "05_pick_block.png"),
    "08_bench.ipynb": ("08_lifted_wheel.png", "08_fit.png", "08_allan.png", "08_release.png",
                       "08_pwm.png"),
    "06_firmware.ipynb": ("06_chip_vs_python.png", "06_isr_timing.png", "06_overrun.png"),
    "07_ekf.ipynb": ("07_fall_prediction.png", "07_push_estimates.png", "07_nees_nis.png",
                     "07_qr_tradeoff.png", "07_eigenvalues.png"),
    "09_arm_vision.ipynb": ("09_camera_frame.png", "09_localisation.png", "09_grip_force.png"),
    "10_auto_tuning.ipynb": ("10_history.png", "10_compare_step.png", "10_compare_push.png",
                             "10_arm_history.png", "10_arm_step.png"),
}
# Notebooks that need the AVR toolchain and the emulator (CI installs them).
NEEDS_CHIP = {"06_firmware.ipynb"}


@pytest.mark.parametrize("name", sorted(NOTEBOOK_FIGURES))
def test_the_notebook_runs_and_writes_its_figures(name, tmp_path, monkeypatch):
    if name in NEEDS_CHIP:
        from tests.avr_tools import chip_missing

        if chip_missing():
            pytest.skip(f"AVR toolchain or emulator missing: {chip_missing()}")
    # The kernel inherits these: short simulations, figures in a scratch directory.
    monkeypatch.setenv("BOTLAB_QUICK", "1")
    monkeypatch.setenv("BOTLAB_FIGURES", str(tmp_path))
    notebook = nbformat.read(NOTEBOOKS / name, as_version=4)
    # The kernel starts in notebooks/, as Jupyter starts it; a failing cell raises here.
    NotebookClient(notebook, timeout=600, kernel_name="python3",
                   resources={"metadata": {"path": str(NOTEBOOKS)}}).execute()
    errors = [output for cell in notebook.cells if cell.cell_type == "code"
              for output in cell.get("outputs", []) if output.get("output_type") == "error"]
    assert not errors
    # Prose between the code: a story, not a script.
    kinds = [cell.cell_type for cell in notebook.cells]
    assert kinds.count("markdown") >= 5 and kinds[0] == "markdown"
    for figure in NOTEBOOK_FIGURES[name]:
        path = tmp_path / figure
        assert path.is_file() and path.stat().st_size > 10_000, figure
