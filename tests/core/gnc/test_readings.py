"""Only sensor readings reach the chaser's GNC and its arm: the interfaces take frozen
reading records, and the modules run without the simulator."""

import dataclasses
import subprocess
import sys
import typing

import numpy as np
import pytest
import tomllib

from capturekit.core.arm.servo import ArmServo
from capturekit.core.gnc.closed_loop import ClosedLoopGNC
from capturekit.core.gnc.control import NavState
from capturekit.core.gnc.readings import ArmReadings, GyroReading, WristWrench
from tests.conftest import REPO


def test_reading_records_cannot_change_after_they_were_read():
    rate = np.array([0.1, 0.2, 0.3])
    g = GyroReading(1.0, rate)
    rate[0] = 9.0  # the sensor's buffer reused: the record keeps what was read
    assert g.rate_rad_s[0] == 0.1
    with pytest.raises(ValueError):
        g.rate_rad_s[0] = 1.0
    with pytest.raises(dataclasses.FrozenInstanceError):
        g.time_s = 2.0  # type: ignore[misc]
    r = ArmReadings(0.0, np.zeros(6), np.zeros(6), WristWrench(np.ones(3), np.zeros(3)))
    for arr in (r.joint_angles_rad, r.joint_rates_rad_s, r.wrist.force_n, r.wrist.torque_nm):
        with pytest.raises(ValueError):
            arr[0] = 1.0
    with pytest.raises(ValueError, match="joint_angles_rad"):
        ArmReadings(0.0, np.zeros(5), np.zeros(6))


def test_a_record_copies_what_could_still_change_and_keeps_what_cannot():
    """Validated once, where made: an array still writable, a view of another array, the
    wrong dtype or a list is copied into a read-only array of its own; a float64 array of
    the right shape that is read-only and owns its memory (a sensor's fresh reading) is
    kept as it is."""
    own = np.arange(6.0)
    own.setflags(write=False)
    writable = np.arange(6.0)
    base = np.arange(12.0)
    view = base[6:]
    view.setflags(write=False)  # read-only, but base can still change it
    ints = np.arange(6)
    ints.setflags(write=False)
    r = ArmReadings(0.0, own, view)
    assert r.joint_angles_rad is own
    assert r.joint_rates_rad_s is not view
    base[6] = 99.0
    assert r.joint_rates_rad_s[0] == 6.0
    for value in (writable, ints, list(range(6))):
        kept = ArmReadings(0.0, value, own).joint_angles_rad
        assert kept is not value and kept.dtype == np.float64 and not kept.flags.writeable
    kept = ArmReadings(0.0, writable, own).joint_angles_rad
    writable[0] = 5.0
    assert kept[0] == 0.0
    f = np.ones(3)
    f.setflags(write=False)
    assert WristWrench(f, np.zeros(3)).force_n is f


def test_the_gnc_and_the_arm_servo_are_handed_readings_only():
    """The entry points the simulator calls take reading records and the navigation's
    state; the servo is built from the scenario without the simulator's models."""
    hints = typing.get_type_hints(ClosedLoopGNC.update)
    assert hints == {"gyro": GyroReading, "arm": ArmReadings | None, "return": NavState}
    assert typing.get_type_hints(ArmServo.torques)["readings"] is ArmReadings
    assert typing.get_type_hints(ArmServo.on_nav)["nav"] is NavState
    init = set(typing.get_type_hints(ArmServo.__init__)) - {"return"}
    assert init == {
        "scenario",
        "planner",
        "control_dt_s",
        "hold_joint_inertia",
        "auto_start",
        "close_gripper",
        "dynamics",
    }


def test_gnc_and_arm_modules_import_without_the_simulator():
    """The chaser's GNC and arm code loads and imports nothing of the simulator, the
    renderer or DART (the import-linter contract checks every module; this the process)."""
    code = (
        "import sys, pkgutil, importlib, capturekit.core.gnc as g, capturekit.core.arm as a\n"
        "for pkg in (g, a):\n"
        "    for m in pkgutil.iter_modules(pkg.__path__):\n"
        "        importlib.import_module(pkg.__name__ + '.' + m.name)\n"
        "bad = [m for m in sys.modules if m.split('.')[0] in ('dartpy', 'moderngl', 'cv2')\n"
        "       or m.startswith(('capturekit.sim', 'capturekit.stages', 'capturekit.render'))]\n"
        "print(bad)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=REPO)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "[]"


def test_the_sensors_only_contract_is_declared():
    """The import contract that keeps the simulator out of GNC and arm is in pyproject
    (``tests/test_architecture.py`` runs import-linter on all contracts)."""
    config = tomllib.loads((REPO / "pyproject.toml").read_text())
    contracts = config["tool"]["importlinter"]["contracts"]
    ours = [c for c in contracts if c["name"].startswith("Only sensors in the chaser's loop")]
    assert len(ours) == 1
    c = ours[0]
    assert c["type"] == "forbidden"
    assert set(c["source_modules"]) == {"capturekit.core.gnc", "capturekit.core.arm"}
    assert {"capturekit.sim", "capturekit.stages", "dartpy"} <= set(c["forbidden_modules"])
