"""Bad input: clear errors naming file, key and problem, before anything runs; never a traceback."""

from __future__ import annotations

import subprocess
import sys
import textwrap

import pytest

from rover_mj.errors import InputError
from rover_mj.scenario import load_scenario, scenario_from_dict

GOOD_ROVER = '[[rovers]]\nname = "leader"\n'


def write(tmp_path, text, name="scenario.toml"):
    p = tmp_path / name
    p.write_text(textwrap.dedent(text))
    return p


@pytest.mark.parametrize("body,key,words", [
    ('[[rovers]]\nname = "a"\nmodel = "tank"\n', "rovers[0].model", "unknown rover model"),
    ('[[rovers]]\nname = "a"\nmass_kg = 0\n', "rovers[0].mass_kg", "> 0"),
    ('[[rovers]]\nname = "a"\nmass_kg = -3\n', "rovers[0].mass_kg", "> 0"),
    # a point mass ignores wheel sizes, but a negative one is a slip, refused as elsewhere
    ('[[rovers]]\nname = "a"\nwheel_radius_m = -1\n', "rovers[0].wheel_radius_m", "> 0"),
    ('[[rovers]]\nname = "a"\nf_max_n = 0.0\n', "rovers[0].f_max_n", "> 0"),
    ('[[rovers]]\nname = "a"\nf_max = 45.0\n', "rovers[0].f_max", "did you mean 'f_max_n'"),
    ('[[rovers]]\nname = "a"\nmass_kg = "heavy"\n', "rovers[0].mass_kg", "must be a number"),
    ('[[rovers]]\nname = "a"\nmass_kg = nan\n', "rovers[0].mass_kg", "finite"),
    ('[[rovers]]\nname = "a"\n[[rovers]]\nname = "a"\n', "rovers[1].name", "unique"),
    ('[phsyics]\ndt_s = 0.001\n' + GOOD_ROVER, "phsyics", "did you mean 'physics'"),
    ('[physics]\ndt_s = -0.001\n' + GOOD_ROVER, "physics.dt_s", "> 0"),
    (GOOD_ROVER + '[[phases]]\nkind = "strait"\n', "phases[0].kind", "did you mean 'straight'"),
    (GOOD_ROVER + '[[phases]]\nkind = "straight"\nduration_s = -1\n', "phases[0].duration_s", ">= 0"),
    (GOOD_ROVER + '[[phases]]\nkind = "turn"\nduration_s = 1\n', "phases[0]", "exactly one of"),
    (GOOD_ROVER + '[[phases]]\nkind = "turn"\nturn_radius_m = -2\n', "phases[0].turn_radius_m", "> 0"),
    # a stop of 0 s is "to the end": not before another phase (which would never run)
    (GOOD_ROVER + '[[phases]]\nkind = "stop"\nduration_s = 0\n[[phases]]\nkind = "straight"\n'
     'duration_s = 1\nspeed_m_s = 1\n', "phases[0].duration_s", "only the last phase"),
    # a turn at speed 0, set or carried over from a stop: the heading is the velocity's
    (GOOD_ROVER + '[[phases]]\nkind = "turn"\nturn_rate_rad_s = 0.5\nduration_s = 2\n'
     'speed_m_s = 0\n', "phases[0].speed_m_s", "turn at speed 0"),
    (GOOD_ROVER + '[[phases]]\nkind = "stop"\nduration_s = 1\n[[phases]]\nkind = "turn"\n'
     'turn_radius_m = 5\nuntil_heading_deg = 90\n', "phases[1].speed_m_s", "carried over"),
    ('terrain_map = "missing.toml"\n' + GOOD_ROVER, "", "No such file"),
    ('name = "x"\nrovers = 3\n', "rovers", "must be a list"),
    ('name = \n', "", "TOML syntax error"),
    ('seed = -1\n' + GOOD_ROVER, "seed", "[0, 2^63)"),
    ('[[rovers]]\nname = "a\\u0000b"\n', "rovers[0].name", "control characters"),
    ('[[rovers]]\nname = "  "\n', "rovers[0].name", "non-blank"),
    ('[[rovers]]\nname = "a"\nstart_xy_m = [1e300, 0.0]\n', "rovers[0].start_xy_m", "beyond"),
    ('[[rovers]]\nname = "a"\n[rovers.external]\nfile = "car.xml"\n', "rovers[0].external",
     "only read for"),
])
def test_scenario_errors_name_file_key_and_reason(tmp_path, body, key, words):
    path = write(tmp_path, body)
    with pytest.raises(InputError) as info:
        load_scenario(path)
    err = info.value
    assert words in str(err)
    assert key in str(err)
    if "missing.toml" in body:
        assert "missing.toml" in err.file
    else:
        assert err.file == str(path)


def test_rover_model_missing_required_names(tmp_path, monkeypatch):
    # a model file without the names its adapter needs is refused naming the model and the name
    from rover_mj.rovers import REGISTRY
    bad = tmp_path / "bad.xml"
    bad.write_text('<mujoco><worldbody><body name="base"><joint name="x" type="slide"/>'
                   '<geom name="hull" size="0.3"/></body></worldbody></mujoco>')
    pm = REGISTRY["point_mass"]
    monkeypatch.setattr(type(pm), "mjcf_path", lambda self, *args: bad)
    from rover_mj.sim import Simulation
    with pytest.raises(InputError) as info:
        Simulation(scenario_from_dict({"rovers": [{"name": "a"}]}))
    assert "bad.xml" in str(info.value) and "'y'" in str(info.value)


def _cli(*args, cwd):
    return subprocess.run([sys.executable, "-m", "rover_mj", *args], capture_output=True,
                          text=True, cwd=cwd, timeout=120)


def test_cli_bad_scenario_one_line_no_traceback_nothing_written(tmp_path):
    path = write(tmp_path, '[[rovers]]\nname = "a"\nmass_kg = -1\n')
    out = tmp_path / "out"
    proc = _cli("run", str(path), "--out", str(out), cwd=tmp_path)
    assert proc.returncode == 2
    assert "Traceback" not in proc.stderr
    assert str(path) in proc.stderr and "rovers[0].mass_kg" in proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1
    assert not out.exists()


def test_cli_bad_arguments(tmp_path):
    proc = _cli("run", "--duration", "abc", cwd=tmp_path)
    assert proc.returncode == 2 and "Traceback" not in proc.stderr and "--duration" in proc.stderr
    proc = _cli("fly", cwd=tmp_path)
    assert proc.returncode == 2 and "Traceback" not in proc.stderr
    proc = _cli("run", str(tmp_path / "nope.toml"), cwd=tmp_path)
    assert proc.returncode == 2 and "file not found" in proc.stderr and "nope.toml" in proc.stderr


@pytest.mark.slow
def test_cli_runs_a_scenario(tmp_path):
    out = tmp_path / "run"
    proc = _cli("run", "--duration", "0.5", "--out", str(out), cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert (out / "results.json").exists() and (out / "run.mcap").exists()
    assert not list(out.glob("*.part"))


def test_cli_world_writes_mjcf_that_loads(tmp_path):
    import mujoco

    out = tmp_path / "world.xml"
    proc = _cli("world", "--xml", str(out), cwd=tmp_path)  # the default: the paper mission
    assert proc.returncode == 0, proc.stderr
    m = mujoco.MjModel.from_xml_path(str(out))
    assert m.nu == 6 and m.geom("zone/southern crater").id >= 0


def test_cli_viewer_without_display_says_so_before_running(tmp_path):
    import os

    env = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY")}
    out = tmp_path / "out"
    proc = subprocess.run([sys.executable, "-m", "rover_mj", "run", "--viewer", "--duration", "1",
                           "--out", str(out)], capture_output=True, text=True, env=env,
                          cwd=tmp_path, timeout=120)
    assert proc.returncode == 2 and "no display" in proc.stderr and "Traceback" not in proc.stderr
    assert not out.exists()


@pytest.mark.slow
def test_cli_render_writes_png_frames(tmp_path):
    frames = tmp_path / "frames"
    proc = _cli("run", "--duration", "1", "--render", str(frames), "--render-fps", "5",
                "--no-rrd", "--out", str(tmp_path / "out"), cwd=tmp_path)
    if proc.returncode == 2 and "offscreen rendering is unavailable" in proc.stderr:
        pytest.skip("no offscreen GL on this machine")
    assert proc.returncode == 0, proc.stderr
    pngs = sorted(frames.glob("frame_*.png"))
    assert len(pngs) == 5  # 1 s at 5 frames per simulated second
    assert pngs[0].read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


@pytest.mark.parametrize("base,words,in_base", [
    ('[[rovers]]\nname = "l"\nk_p_s1 = -1.0\n', "rovers[0].k_p_s1: must be > 0", True),
    ('terrain_map = 5\n[[rovers]]\nname = "l"\n', "terrain_map: must be a string", True),
    ('extends = "../child/c.toml"\n[[rovers]]\nname = "l"\n', "cycle", True),
    (None, "no such scenario file", False),
])
def test_extends_errors_name_the_file_they_are_in(tmp_path, base, words, in_base):
    (tmp_path / "base").mkdir()
    (tmp_path / "child").mkdir()
    if base is not None:
        (tmp_path / "base" / "s.toml").write_text(base)
    child = tmp_path / "child" / "c.toml"
    child.write_text('extends = "../base/s.toml"\nname = "c"\n')
    with pytest.raises(InputError) as info:
        load_scenario(child)
    assert words in str(info.value)
    assert (info.value.file.endswith("s.toml") if in_base else info.value.file == str(child))


@pytest.mark.parametrize(("override", "key", "words"), [
    ('"rovers[1]" = 5\n', "rovers[1]", "must be a table of rover keys"),
    ('["rovers[x]"]\nmass_kg = 3.0\n', "rovers[x]", "rovers[*] or rovers[N]"),
    ('["rovers[-1]"]\nmass_kg = 3.0\n', "rovers[-1]", "rovers[*] or rovers[N]"),
    ('["rovers[5]"]\nmass_kg = 3.0\n', "rovers[5]", "no rover 5"),
    ('["rovers[*]"]\nmass_kg = "heavy"\n', "rovers[0].mass_kg", "must be a number"),
])
def test_malformed_rover_overrides_under_extends_are_one_line(tmp_path, override, key, words):
    """Issue 18: a per-rover override that is not a table, or selects rovers with anything
    but * or a non-negative index, is refused naming the file and the key (it raised an
    AttributeError / ValueError traceback before)."""
    (tmp_path / "base.toml").write_text('[[rovers]]\nname = "l"\n[[rovers]]\nname = "f"\n'
                                        'start_xy_m = [2.5, 0.0]\n')
    child = tmp_path / "child.toml"
    child.write_text('extends = "base.toml"\n' + override)
    with pytest.raises(InputError) as info:
        load_scenario(child)
    assert info.value.key == key and words in str(info.value), str(info.value)
    assert info.value.file == str(child)


def test_extends_merges_over_the_base_and_keeps_its_relative_paths(tmp_path):
    (tmp_path / "base").mkdir()
    (tmp_path / "child").mkdir()
    (tmp_path / "base" / "t.toml").write_text(
        '[default]\nname = "e"\nkind = "easy"\nmu = 0.2\nbeta_s_per_m = 0.1\n')
    (tmp_path / "base" / "s.toml").write_text(
        'terrain_map = "t.toml"\nseed = 3\n[[rovers]]\nname = "l"\n[[rovers]]\nname = "f"\n'
        'mass_kg = 20.0\n')
    child = tmp_path / "child" / "c.toml"
    child.write_text('extends = "../base/s.toml"\nseed = 4\n["rovers[1]"]\nmass_kg = 25.0\n')
    sc = load_scenario(child)
    assert sc.seed == 4 and [r.mass_kg for r in sc.rovers] == [30.0, 25.0]
    assert sc.terrain_path().resolve() == (tmp_path / "base" / "t.toml").resolve()


def test_files_that_are_not_toml_text_are_refused_in_one_line(tmp_path):
    """Non-UTF-8 bytes, a special file and a file beyond the size limit: refused naming the
    file, before anything is read in full (/dev/zero would otherwise be read forever)."""
    from rover_mj.config import MAX_INPUT_BYTES

    bad = tmp_path / "latin1.toml"
    bad.write_bytes('name = "caf\xe9"\n'.encode("latin-1"))
    with pytest.raises(InputError, match="not UTF-8"):
        load_scenario(bad)
    with pytest.raises(InputError, match="not a regular file"):
        load_scenario("/dev/zero")
    big = tmp_path / "big.toml"
    big.write_bytes(b"#" * (MAX_INPUT_BYTES + 1))
    with pytest.raises(InputError, match="larger than 16 MB"):
        load_scenario(big)


def test_terrain_files_that_are_not_text_are_refused_too(tmp_path):
    from rover_mj.terrain import load_terrain_map

    with pytest.raises(InputError, match="not a regular file"):
        load_terrain_map("/dev/zero")
    bad = tmp_path / "map.toml"
    bad.write_bytes(b"\xff\xfe")
    with pytest.raises(InputError, match="not UTF-8"):
        load_terrain_map(bad)


def test_a_run_too_long_to_log_is_refused_before_anything_is_written(tmp_path):
    """--duration 1e9 on the demo (bounded: its archive, >= 60 TB, cannot fit on the disk)
    and dt_s = 1e-9 (finer than a run may step): exit 2, one line naming the key, and no
    output folder (issue 18). A run that keeps its whole log (Simulation.run) is refused
    past MAX_LOG_BYTES, naming the key too."""
    import subprocess
    import sys

    from rover_mj.fleet_loop import check_run_size
    from rover_mj.paths import experiments_dir

    demo = experiments_dir() / "demo" / "scenario.toml"
    (tmp_path / "dt.toml").write_text(f'extends = "{demo.as_posix()}"\n[physics]\ndt_s = 1e-9\n')
    for args, key, words in ((["run", str(demo), "--duration", "1e9"], "<cli>: --duration",
                              "GB free"),
                             (["run", str(tmp_path / "dt.toml")], "physics.dt_s", "finer than")):
        out = tmp_path / "out"
        p = subprocess.run([sys.executable, "-m", "rover_mj", *args, "--out", str(out)],
                           capture_output=True, text=True, timeout=120)
        assert p.returncode == 2, p.stderr
        lines = p.stderr.strip().splitlines()
        assert len(lines) == 1 and key in lines[0] and words in lines[0], p.stderr
        assert not out.exists()
    sc = load_scenario(demo)
    with pytest.raises(InputError, match="--duration: the run's log would take .* GiB"):
        check_run_size([sc], 1e6)
    check_run_size([sc], 1e6, bounded=True)  # a bounded run holds no whole log


def test_a_key_or_file_name_with_a_newline_is_quoted_on_one_line(tmp_path):
    """A TOML key may hold any character; the refusal quotes it escaped (the fuzz found a
    two-line message for ``"a\\nb" = 1`` under [formation])."""
    path = write(tmp_path, 'name = "x"\n[[rovers]]\nname = "leader"\n[formation]\n"a\\nb" = 1\n')
    with pytest.raises(InputError) as err:
        load_scenario(path)
    assert "\n" not in str(err.value) and "formation.a\\nb: unknown key" in str(err.value)


def test_faults_and_links_are_checked_against_the_duration_on_the_command_line(tmp_path, capsys):
    """rover-mj run --duration D: a fault at 5 s of a 3 s mission is within a 6 s run (it
    was refused against the scenario's 3 s), and a fault at 2 s is refused in a 1 s run,
    naming --duration (it was accepted, and never acted)."""
    from rover_mj.cli import main

    body = ('[[rovers]]\nname = "leader"\n[[rovers]]\nname = "f1"\nstart_xy_m = [2.5, 0.0]\n'
            '[[phases]]\nkind = "straight"\nduration_s = 3.0\nspeed_m_s = 1.0\n'
            '[[faults]]\nt_s = {t}\nrover = "f1"\nkind = "f_max"\nfraction = 0.5\n')
    late = write(tmp_path, body.format(t=5.0), "late.toml")
    with pytest.raises(InputError, match=r"faults\[0\]\.t_s.*\[0, 3\) s"):
        load_scenario(late)
    out = tmp_path / "out"
    assert main(["run", str(late), "--out", str(out), "--duration", "6", "--progress", "off",
                 "--no-rrd"]) == 0
    assert (out / "results.json").is_file()
    # its archive is read back against the run it records, not the scenario's 3 s
    assert main(["view", str(out / "run.mcap"), "--rrd", str(tmp_path / "v.rrd")]) == 0
    capsys.readouterr()
    early = write(tmp_path, body.format(t=2.0), "early.toml")
    assert main(["run", str(early), "--out", str(tmp_path / "out2"), "--duration", "1",
                 "--progress", "off", "--no-rrd"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "faults[0].t_s" in err[0] and "[0, 1) s, --duration" in err[0], err
    assert not (tmp_path / "out2").exists()


def test_a_rover_that_starts_inside_an_obstacle_is_refused(tmp_path):
    """Its hull (0.3 m) at the centre of a 1 m rock, 1.3 m deep: refused in one line naming
    the rover's start and the obstacle (MuJoCo threw the follower out at 11 m/s, against the
    ~1.3 m/s its F_max allows). 1.31 m from the centre, just clear, it loads."""
    (tmp_path / "map.toml").write_text(
        '[default]\nname = "easy"\nkind = "easy"\nmu = 0.1\nbeta_s_per_m = 0.07\n'
        '[[zones]]\nname = "rock"\nkind = "obstacle"\nshape = "circle"\ncenter_m = [2.5, 5.0]\n'
        'radius_m = 1.0\n')
    body = ('terrain_map = "map.toml"\n[[rovers]]\nname = "leader"\n[[rovers]]\nname = "f1"\n'
            'start_xy_m = [{x}, 5.0]\n[[phases]]\nkind = "straight"\nduration_s = 1.0\n'
            'speed_m_s = 1.0\n')
    with pytest.raises(InputError, match=r"f1 starts inside obstacle 'rock'.*overlaps it by 1\.3"
                       ) as info:
        load_scenario(write(tmp_path, body.format(x=2.5)))
    assert info.value.key == "rovers[1].start_xy_m"
    assert load_scenario(write(tmp_path, body.format(x=2.5 + 1.31))).rovers[1].name == "f1"
    # a terrain given in code (as experiments/wedge_random and sweeps do) is checked too
    from rover_mj.sim import Simulation
    from rover_mj.terrain import load_terrain_map

    bare = scenario_from_dict({"rovers": [{"name": "leader"},
                                          {"name": "f1", "start_xy_m": [2.5, 5.0]}]})
    with pytest.raises(InputError, match="f1 starts inside obstacle 'rock'"):
        Simulation(bare, terrain=load_terrain_map(tmp_path / "map.toml"))
