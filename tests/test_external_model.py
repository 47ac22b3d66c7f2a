"""A user's own MJCF (MuJoCo car.xml style) behind the seam, and bad rover-model input.

The fixture tests/fixtures/tendon_car.xml is ours, written in the style of MuJoCo's
model/car/car.xml (tendon "forward"/"turn" motors, cylinder wheels, unnamed free joint,
its own floor). Conformance (state, force, saturation, rest, determinism) is in
test_rover_models.py; here: the actuator map, driving under the formation layer, and every
way the model or its scenario entry can be wrong, each refused before anything runs with
the file, the key and the reason.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from conftest import make_plant

from rover_mj.errors import InputError
from rover_mj.scenario import scenario_from_dict

CAR = Path(__file__).parent / "fixtures" / "tendon_car.xml"


def car_rover(**extra) -> dict:
    ext = {"file": str(CAR)} | extra.pop("external", {})
    return {"name": "car", "model": "external_diff_drive", "mass_kg": 30.0, "f_max_n": 45.0,
            "start_heading_deg": 0.0, "external": ext, **extra}


def variant(tmp_path: Path, old: str, new: str) -> str:
    text = CAR.read_text()
    assert old in text
    p = tmp_path / f"car_variant{len(list(tmp_path.glob('car_variant*.xml')))}.xml"
    p.write_text(text.replace(old, new))
    return str(p)


def test_tendon_map_and_limits_come_from_the_model():
    g = make_plant({"rovers": [car_rover()]}).world.groups[0][0]
    # forward tendon: 0.5 (q_l + q_r), turn: 0.5 (q_r - q_l): ctrl_fwd = tau_R + tau_L,
    # ctrl_turn = tau_R - tau_L, both limited to 6 (the file's ctrlrange)
    assert np.allclose(g._minv[0], [[1.0, 1.0], [1.0, -1.0]], atol=1e-9)
    assert np.allclose(g._u_max[0], [6.0, 6.0])
    assert g._r[0] == pytest.approx(0.1) and g._b[0] == pytest.approx(0.25)
    assert np.allclose(g._axle[0], [-0.05, 0.0], atol=1e-12)  # axle behind the chassis origin
    assert g.mass_kg[0] == pytest.approx(30.0)
    # M_v = m + 2 I_spin / r^2 with I_spin = m_w r^2 / 2 (solid cylinder, 1.5 kg): 31.5 kg
    assert g.effective_mass_kg[0] == pytest.approx(31.5, rel=1e-6)


@pytest.mark.no_loop
def test_straight_drive_reaches_f_max_through_the_tendons():
    """Saturated straight ahead: both wheels at F_max r / 2, so the drive force is F_max. The
    file's own wheel-joint damping c_d = 0.05 N m s/rad is a real drag of 2 c_d / r^2 = 10 N s/m
    on top of the terrain's, so the steady speed is Eq. 68 with it:
    F_max = mu m g + (beta m g + 2 c_d / r^2) v  ->  0.2848 m/s (0.3764 without it)."""
    m, fmax, mu, beta, g0, c_d, r = 30.0, 45.0, 0.3, 0.28, 3.7, 0.05, 0.1
    p = make_plant({"rovers": [car_rover()]}, mu=mu, beta=beta)
    f = np.array([[3.0 * fmax, 0.0]])
    for _ in range(12000):  # 12 s, > 10 time constants M_v / (beta m g) = 1.0 s
        sat = p.step(f)
    assert sat[0]
    g = p.world.groups[0][0]
    ctrl = p.data.ctrl[g._act[0]]
    assert ctrl[0] == pytest.approx(fmax * 0.1, rel=1e-9) and abs(ctrl[1]) < 1e-6 * fmax
    v_bar = (fmax - mu * m * g0) / (beta * m * g0 + 2.0 * c_d / r**2)
    # 1 % as for rover_mj's own wheeled rover (measured: -0.04 %)
    assert p.observe().speed_m_s[0] == pytest.approx(v_bar, rel=0.01)


def test_follows_a_formation_with_the_paper_laws():
    """A point-mass leader and two car followers in a line: the followers' law drives the
    user's model into its slots (error < 5 cm after the rendezvous and 10 s straight)."""
    from rover_mj.sim import Simulation

    rov = [{"name": "leader", "mass_kg": 45.0, "f_max_n": 90.0, "start_heading_deg": 0.0},
           car_rover(name="c1", start_xy_m=[-0.5, -2.0], k_s2=16.0, c_s1=16.0, p_s1=1.0),
           car_rover(name="c2", start_xy_m=[-0.5, -4.5], k_s2=16.0, c_s1=16.0, p_s1=1.0)]
    for r in rov[1:]:
        r["start_heading_deg"] = 0.0
    sc = scenario_from_dict({"rovers": rov, "formation": {"shape": "line", "spacing_m": 2.5},
                             "phases": [{"kind": "rendezvous", "timeout_s": 20.0},
                                        {"kind": "straight", "duration_s": 10.0, "speed_m_s": 0.5}]})
    res = Simulation(sc).run(log_every=10)
    assert not res.aborted
    assert res.events_of("in_formation")
    last = res.t_s > res.t_s[-1] - 2.0
    assert np.hypot(*res.e_m[last].reshape(-1, 2).T).max() < 0.05
    assert res.speed_m_s()[-1, 0] == pytest.approx(0.5, rel=0.02)


@pytest.mark.no_loop
@pytest.mark.parametrize("change,key,words", [
    ({"external": {"actuators": ["forward", "yaw"]}}, "actuator 'yaw'", "needs a actuator named 'yaw'"),
    ({"external": {"body": "rover"}}, "body 'rover'", "set it in [rovers.external]"),
    ({"external": {"right_joint": "left", "left_joint": "right"}}, "body 'car'",
     "left wheel must be to the left"),
    ({"f_max_n": 100.0}, "actuator forward / turn", "less than F_max = 100 N"),
    ({"mass_kg": 45.0}, "rovers[0].mass_kg", "set mass_kg = 30"),
    ({"external": {"file": "nowhere/car.xml"}}, "rovers[0].external.file", "no such file"),
    ({"external": {"file": ""}}, "rovers[0].external.file", "is required"),
    ({"lookahead_m": 0.0}, "rovers[0].lookahead_m", "> 0"),
])
def test_bad_external_model_input(change, key, words):
    with pytest.raises(InputError) as info:
        scenario_from_dict({"rovers": [car_rover(**change)]})
    assert key in str(info.value) and words in str(info.value), str(info.value)


def test_model_file_faults(tmp_path):
    cases = [
        # the centre of mass behind the axle (chassis box moved back): yaw-unstable forward
        (variant(tmp_path, 'pos="0.12 0 0.06" mass="27"', 'pos="-0.25 0 0.06" mass="27"'),
         "centre of mass", "body car"),
        # a velocity servo instead of a motor
        (variant(tmp_path, '<motor name="turn" tendon="turn" ctrlrange="-6 6"/>',
                 '<velocity name="turn" tendon="turn" kv="10" ctrlrange="-6 6"/>'),
         "plain motor", "actuator 'turn'"),
        # torque limits of the joints too low for F_max (0.5 N m per wheel: 10 N at r = 0.1)
        (variant(tmp_path, 'actuatorfrcrange="-3 3"', 'actuatorfrcrange="-0.5 0.5"'),
         "deliver at most 10 N", "actuator forward / turn"),
        # not an MJCF at all
        (variant(tmp_path, "<mujoco", "<mujocx"), "does not load", ""),
        # an attribute MuJoCo's parser rejects: its message spans lines (issue 18)
        (variant(tmp_path, 'pos="0.12 0 0.06" mass="27"', 'pos="0.12 0 x" mass="27"'),
         "does not load", ""),
    ]
    for path, words, key in cases:
        with pytest.raises(InputError) as info:
            scenario_from_dict({"rovers": [car_rover(external={"file": path})]})
        assert words in str(info.value) and key in str(info.value), str(info.value)
        assert info.value.file == path
        assert "\n" not in str(info.value)  # one line, whatever MuJoCo's message was


def test_diff_drive_bad_geometry_is_refused():
    base = {"name": "w", "model": "diff_drive"}
    for field, value, words in [("wheel_radius_m", 0.0, "> 0"), ("track_m", -0.5, "> 0"),
                                ("com_offset_m", -0.05, "ahead of the axle"),
                                ("com_offset_m", 0.0, "ahead of the axle")]:
        with pytest.raises(InputError) as info:
            scenario_from_dict({"rovers": [base | {field: value}]})
        assert f"rovers[0].{field}" in str(info.value) and words in str(info.value)


def test_cli_refuses_a_bad_model_before_running(tmp_path):
    bad = variant(tmp_path, 'actuatorfrcrange="-3 3"', 'actuatorfrcrange="-0.5 0.5"')
    sc = tmp_path / "s.toml"
    sc.write_text(f'[[rovers]]\nname = "car"\nmodel = "external_diff_drive"\nmass_kg = 30.0\n'
                  f'[rovers.external]\nfile = "{Path(bad).name}"\n')  # relative to the scenario
    out = tmp_path / "out"
    proc = subprocess.run([sys.executable, "-m", "rover_mj", "run", str(sc), "--out", str(out)],
                          capture_output=True, text=True)
    assert proc.returncode == 2
    assert "Traceback" not in proc.stderr
    assert Path(bad).name in proc.stderr and "F_max" in proc.stderr
    assert not out.exists()


def test_wheel_joints_outside_the_chassis_are_refused(tmp_path):
    """A file whose named wheel hinge belongs to another body tree (only the chassis subtree
    is attached): refused naming the joint, not an AttributeError while building."""
    path = variant(tmp_path, '</worldbody>', '<body name="spare"><joint name="spare_hinge"/>'
                   '<geom size="0.05"/></body></worldbody>')
    with pytest.raises(InputError) as info:
        scenario_from_dict({"rovers": [car_rover(external={"file": path,
                                                           "right_joint": "spare_hinge"})]})
    assert "joint 'spare_hinge'" in str(info.value) and "not inside" in str(info.value)


@pytest.mark.slow
def test_an_archive_is_viewed_with_the_model_it_attached(tmp_path):
    """rover-mj view (result_from_archive) reads an external rover's model from the archive's
    attachment (rovers/<name>.xml), not from the file the scenario named: that file was
    relative to the scenario, and may have moved or gone (here: deleted after the run)."""
    import shutil

    from rover_mj.cli import main
    from rover_mj.sinks.archive import result_from_archive

    work = tmp_path / "work"
    work.mkdir()
    shutil.copy(CAR, work / "car.xml")
    (work / "scenario.toml").write_text(
        'name = "car_view"\n[[rovers]]\nname = "leader"\nstart_heading_deg = 0.0\n'
        '[[rovers]]\nname = "car"\nmodel = "external_diff_drive"\nmass_kg = 30.0\n'
        'f_max_n = 45.0\nstart_xy_m = [0.0, -2.5]\nstart_heading_deg = 0.0\n'
        '[rovers.external]\nfile = "car.xml"\n'
        '[[phases]]\nkind = "straight"\nduration_s = 1.0\nspeed_m_s = 0.5\n')
    out = tmp_path / "out"
    assert main(["run", str(work / "scenario.toml"), "--out", str(out), "--progress", "off",
                 "--no-rrd"]) == 0
    shutil.rmtree(work)
    sc, _, res = result_from_archive(out / "run.mcap")
    assert res.names == ("leader", "car") and res.t_s.size > 0
    assert sc.rovers[1].model == "external_diff_drive"
    assert main(["view", str(out / "run.mcap"), "--rrd", str(tmp_path / "v.rrd")]) == 0
    assert (tmp_path / "v.rrd").stat().st_size > 1000


def test_a_batch_resolves_a_relative_model_file_once(tmp_path, monkeypatch):
    """A scenario loaded by a relative path (s/scenario.toml) whose external rover names
    its model relative to it (car.xml): BatchSimulation builds the world (it resolved the
    file against the scenario's folder twice: s/s/car.xml, "rover model does not load")."""
    import shutil

    from rover_mj.batch import BatchSimulation
    from rover_mj.scenario import load_scenario

    (tmp_path / "s").mkdir()
    shutil.copy(CAR, tmp_path / "s" / "car.xml")
    (tmp_path / "s" / "scenario.toml").write_text(
        '[[rovers]]\nname = "car"\nmodel = "external_diff_drive"\nmass_kg = 30.0\n'
        'f_max_n = 45.0\nstart_heading_deg = 0.0\n[rovers.external]\nfile = "car.xml"\n'
        '[[phases]]\nkind = "straight"\nduration_s = 0.01\nspeed_m_s = 0.5\n')
    monkeypatch.chdir(tmp_path)
    sc = load_scenario("s/scenario.toml")
    batch = BatchSimulation([(sc, None)])
    assert batch.plant.n == 1
