"""`python -m jaxquat ape|rpe`: evo's table, --save, --plot, formats, bad arguments, the cache.

In-process through `jaxquat.__main__.main` (with `--no-cache`, so the test process's JAX
configuration is untouched); one subprocess checks the persistent compilation cache.
"""

import json
import os
import re
import subprocess
import sys

import jax
import numpy as np
import pytest
from evo.core import metrics as evo_metrics
from evo.tools import file_interface

import jaxquat as jq
from jaxquat.__main__ import main
from jaxquat._cli_metrics import compilation_cache_dir

from helpers import assert_close
from trajectories import kitti_drive, perturbed, tum_reference, write_kitti, write_tum

STATS = ("max", "mean", "median", "min", "rmse", "sse", "std")  # evo prints them sorted


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    folder = tmp_path_factory.mktemp("cli")
    stamps, ref = tum_reference(step=10)
    est = perturbed(ref)
    write_tum(folder / "gt.txt", stamps + 1000.0, ref)
    write_tum(folder / "est.txt", stamps + 1000.002, est)  # stamps 2 ms off: associated
    write_tum(folder / "gt.csv", stamps + 1000.0, ref, sep=",")
    write_tum(folder / "est.csv", stamps + 1000.0, est, sep=",")
    kref, kest = kitti_drive(n=200)
    write_kitti(folder / "kgt.txt", kref)
    write_kitti(folder / "kest.txt", kest)
    write_kitti(folder / "kshort.txt", kest[:150])
    return folder, est, ref


def _table(text):
    values = dict(re.findall(r"^\s*(\w+)\t(-?[0-9.]+)$", text, flags=re.M))
    assert sorted(values) == sorted(STATS), text
    return {k: float(v) for k, v in values.items()}


def _read_pose_file(path, fmt):
    if fmt == "kitti":
        _, p, q = jq.io.read_kitti(path)
    else:
        _, p, q = jq.io.read_trajectory(path, fmt)
    return np.concatenate([q, p], axis=1)


def test_ape_prints_evo_table_and_saves_the_stats(files, tmp_path, capsys):
    folder, _, _ = files
    out_json = tmp_path / "ape.json"
    code = main(
        [
            "ape",
            str(folder / "est.txt"),
            str(folder / "gt.txt"),
            "--align",
            "--scale",
            "--relation",
            "full",
            "--save",
            str(out_json),
            "--no-cache",
        ]
    )
    printed = capsys.readouterr().out
    assert code == 0
    assert "matched 300 of 300 poses" in printed
    assert "APE w.r.t. full transformation (unit-less)\n(with Sim(3) Umeyama alignment)" in printed
    table = _table(printed)
    saved = json.loads(out_json.read_text())
    est, ref = (_read_pose_file(folder / n, "tum") for n in ("est.txt", "gt.txt"))
    with jax.enable_x64(True):
        errors = jq.metrics.ape(est, ref, align="sim3", relation="full")
        expected = {k: float(v) for k, v in jq.metrics.stats(errors).items()}
    assert saved["stats"] == expected  # the JSON holds exactly metrics.stats (float64)
    assert_close(saved["errors"], errors, atol=0.0)
    assert len(saved["timestamps"]) == 300 and saved["align"] == "sim3"
    assert abs(saved["alignment"]["scale"] - 1 / 1.3) < 0.01  # the estimate was scaled by 1.3
    for k in STATS:
        assert abs(table[k] - expected[k]) <= 5e-7  # printed with 6 decimals


def test_rpe_on_kitti_files_matches_evo_and_plots(files, tmp_path, capsys):
    folder, _, _ = files
    png, out_json = tmp_path / "rpe.png", tmp_path / "rpe.json"
    code = main(
        [
            "rpe",
            str(folder / "kest.txt"),
            str(folder / "kgt.txt"),
            "--format",
            "kitti",
            "--delta",
            "5",
            "--relation",
            "rotation_angle",
            "--plot",
            str(png),
            "--save",
            str(out_json),
            "--no-cache",
        ]
    )
    printed = capsys.readouterr().out
    assert (
        code == 0
        and "RPE w.r.t. rotation angle in radians (rad)\nfor delta = 5 (frames)" in printed
    )
    metric = evo_metrics.RPE(evo_metrics.PoseRelation.rotation_angle_rad, delta=5, all_pairs=True)
    metric.process_data(
        tuple(
            file_interface.read_kitti_poses_file(str(folder / n)) for n in ("kgt.txt", "kest.txt")
        )
    )
    saved = json.loads(out_json.read_text())
    assert_close(saved["errors"], metric.error, atol=1e-9)
    assert saved["index"] == list(range(5, 200))  # pair (i, i + 5) is reported at i + 5, as evo
    theirs = metric.get_all_statistics()
    for k, v in _table(printed).items():
        assert abs(v - theirs[k]) <= 5e-7
    data = png.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 10_000


def test_association_rules_match_tum_and_evo_when_stamps_compete(tmp_path, capsys):
    """An estimate at twice the reference's rate over part of it: two estimate stamps compete for
    each reference stamp. `--association evo` is evo's own APE (its `associate_trajectories`
    matches each stamp of the shorter file to its nearest, so reference poses repeat); the
    default TUM rule is one to one (the later copy has no other partner within 0.02 s)."""
    from evo.core import sync

    stamps, ref = tum_reference(step=3)
    half = len(stamps) * 2 // 5
    est = perturbed(ref[:half])
    write_tum(tmp_path / "gt.txt", stamps, ref)
    dense_t = np.ravel(np.column_stack([stamps[:half] - 0.003, stamps[:half] + 0.004]))
    write_tum(tmp_path / "est.txt", dense_t, np.repeat(est, 2, axis=0))
    expected = {"evo": 2 * half, "tum": half}
    for rule in ("evo", "tum"):
        args = ["ape", str(tmp_path / "est.txt"), str(tmp_path / "gt.txt"), "--max-diff", "0.02"]
        code = main([*args, "--association", rule, "--no-cache"])
        printed = capsys.readouterr().out
        assert code == 0, printed
        assert f"matched {expected[rule]} of {2 * half} poses" in printed
        i, j = jq.io.associate(dense_t, stamps, 0.02, rule=rule)
        assert len(i) == expected[rule] and np.all(np.abs(dense_t[i] - stamps[j]) <= 0.02)
        if rule == "evo":
            traj_ref = file_interface.read_tum_trajectory_file(str(tmp_path / "gt.txt"))
            traj_est = file_interface.read_tum_trajectory_file(str(tmp_path / "est.txt"))
            traj_ref, traj_est = sync.associate_trajectories(traj_ref, traj_est, max_diff=0.02)
            metric = evo_metrics.APE(evo_metrics.PoseRelation.translation_part)
            metric.process_data((traj_ref, traj_est))
            theirs = metric.get_all_statistics()
            assert traj_ref.num_poses == 2 * half
            for k, v in _table(printed).items():
                assert abs(v - theirs[k]) <= 5e-7, k
        else:
            assert len(set(j.tolist())) == len(j)


def test_csv_format_and_plain_ape(files, capsys):
    folder, est, ref = files
    assert (
        main(
            [
                "ape",
                str(folder / "est.csv"),
                str(folder / "gt.csv"),
                "--format",
                "csv",
                "--no-cache",
            ]
        )
        == 0
    )
    table = _table(capsys.readouterr().out)
    with jax.enable_x64(True):
        rmse = float(jq.metrics.stats(jq.metrics.ape(est, ref))["rmse"])
    assert abs(table["rmse"] - rmse) <= 5e-7


@pytest.mark.parametrize(
    "args, message",
    [
        (
            ["rpe", "est.txt", "gt.txt", "--delta", "0"],
            r"jaxquat\.metrics\.rpe: `delta` must be ≥ 1",
        ),
        (
            ["rpe", "est.txt", "gt.txt", "--delta", "300"],
            r"`delta` = 300 must be less than .* N = 300",
        ),
        (["ape", "est.txt", "gt.txt", "--scale"], r"--scale needs --align"),
        (
            ["ape", "kest.txt", "kshort.txt", "--format", "kitti"],
            r"associated by index .* 200, .* 150",
        ),
        (["ape", "est.txt", "nope.txt"], r"nope\.txt: cannot read"),
        (["ape", "est.txt", "kgt.txt", "--format", "kitti"], r"est\.txt:\d+: expected 12 values"),
        (["ape", "est.txt", "gt.txt", "--offset", "50"], r"only 0 poses matched"),
    ],
)
def test_bad_arguments_exit_2_with_a_message(files, capsys, args, message):
    folder, _, _ = files
    args = [str(folder / a) if a.endswith(".txt") else a for a in args]
    assert main(args + ["--no-cache"]) == 2
    err = capsys.readouterr().err
    assert re.search(message, err), err
    assert "Traceback" not in err


def test_argparse_errors_exit_2(files, capsys):
    folder, _, _ = files
    for bad in (["--relation", "rotation"], ["--delta", "two"], ["--format", "euroc"]):
        with pytest.raises(SystemExit) as exit_info:
            main(["rpe", str(folder / "est.txt"), str(folder / "gt.txt"), *bad])
        assert exit_info.value.code == 2
        assert "invalid" in capsys.readouterr().err


def test_cache_location_and_off_switch(tmp_path):
    assert (
        compilation_cache_dir(environ={"XDG_CACHE_HOME": str(tmp_path)})
        == tmp_path / "jaxquat" / "jax"
    )
    home = compilation_cache_dir(environ={})
    assert home.parts[-3:] == (".cache", "jaxquat", "jax")
    assert compilation_cache_dir(no_cache=True, environ={}) is None
    assert compilation_cache_dir(environ={"JAXQUAT_NO_COMPILATION_CACHE": "1"}) is None
    assert compilation_cache_dir(environ={"JAXQUAT_NO_COMPILATION_CACHE": "0"}) is not None


def test_the_command_line_fills_the_compilation_cache(files, tmp_path):
    """The real command line (a subprocess, as a user runs it) writes compiled programs to the
    cache under $XDG_CACHE_HOME; the second-run time is measured in the README, not here."""
    folder, _, _ = files
    env = {**os.environ, "XDG_CACHE_HOME": str(tmp_path)}
    env.pop("JAXQUAT_NO_COMPILATION_CACHE", None)
    env.pop("JAX_COMPILATION_CACHE_DIR", None)  # the suite's own cache (conftest.py): the CLI would use it
    run = subprocess.run(
        [
            sys.executable,
            "-m",
            "jaxquat",
            "ape",
            str(folder / "est.txt"),
            str(folder / "gt.txt"),
            "--align",
        ],
        capture_output=True,
        text=True,
        timeout=300,
        env=env,
    )
    assert run.returncode == 0, run.stderr
    assert "rmse" in run.stdout
    cached = list((tmp_path / "jaxquat" / "jax").iterdir())
    assert any("_ape_errors" in p.name for p in cached) and any("_align" in p.name for p in cached)
