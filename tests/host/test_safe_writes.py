"""Writes that never destroy: no command replaces what it did not write, outputs never share
storage with inputs, one writer per folder, no temp files left by a killed write."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
import pyvista as pv

from ribpath.cli import main
from ribpath.errors import SceneError
from ribpath.outputs import claim, lock_path
from ribpath.scene import Node, Scene


def _scene(tmp_path, name="s") -> Scene:
    pts = np.random.default_rng(0).normal(size=(50, 3)) * 20
    np.savetxt(tmp_path / f"{name}.txt", pts)
    return Scene([Node("points", "points", pv.PolyData(pts), "template")])


def test_a_scene_is_not_replaced_unless_asked_and_user_files_are_kept(tmp_path) -> None:
    target = tmp_path / "t"
    _scene(tmp_path).save(target)
    (target / "notes.txt").write_text("mine", encoding="utf-8")
    (target / "sub").mkdir()
    (target / "sub" / "more.txt").write_text("mine too", encoding="utf-8")
    other = _scene(tmp_path, "o")
    with pytest.raises(SceneError, match="--force"):
        other.save(target)
    other.save(target, replace=True)
    assert (target / "notes.txt").read_text(encoding="utf-8") == "mine"
    assert (target / "sub" / "more.txt").read_text(encoding="utf-8") == "mine too"
    again = Scene.load(target)
    again.save(target)  # the folder it came from is its own
    assert (target / "notes.txt").exists()


def test_register_into_a_template_scene_is_refused(tmp_path, capsys) -> None:
    _scene(tmp_path).save(tmp_path / "template")
    np.savetxt(tmp_path / "a.txt", np.random.default_rng(1).normal(size=(60, 3)) * 20)
    np.savetxt(tmp_path / "b.txt", np.random.default_rng(2).normal(size=(60, 3)) * 20)
    args = ["register", str(tmp_path / "a.txt"), str(tmp_path / "b.txt")]
    args += ["--method", "registration.icp", "-o", str(tmp_path / "template")]
    before = sorted(p.name for p in (tmp_path / "template").iterdir())
    assert main(args) == 1
    assert "--force" in capsys.readouterr().err
    assert sorted(p.name for p in (tmp_path / "template").iterdir()) == before
    inside = ["register", str(tmp_path / "a.txt"), str(tmp_path / "b.txt"), "--method"]
    inside += ["registration.icp", "-o", str(tmp_path / "a.txt")]
    assert main(inside) == 1
    assert "inside the input" in capsys.readouterr().err


def test_outputs_are_copies_not_links_of_inputs(tmp_path) -> None:
    _scene(tmp_path).save(tmp_path / "in")
    Scene.load(tmp_path / "in").save(tmp_path / "out")
    a, b = tmp_path / "in" / "points.vtp", tmp_path / "out" / "points.vtp"
    assert a.read_bytes() == b.read_bytes()
    assert os.stat(a).st_ino != os.stat(b).st_ino


def test_report_refuses_to_write_over_its_scene_or_a_folder(tmp_path, capsys) -> None:
    _scene(tmp_path).save(tmp_path / "s")
    manifest = (tmp_path / "s" / "scene.json").read_bytes()
    assert main(["report", str(tmp_path / "s"), "-o", str(tmp_path / "s" / "scene.json")]) == 1
    assert "inside the input" in capsys.readouterr().err
    assert (tmp_path / "s" / "scene.json").read_bytes() == manifest
    (tmp_path / "folder").mkdir()
    assert main(["report", str(tmp_path / "s"), "-o", str(tmp_path / "folder")]) == 1
    assert "is a folder" in capsys.readouterr().err
    assert list((tmp_path / "folder").iterdir()) == []
    (tmp_path / "mine.html").write_text("<p>my page</p>", encoding="utf-8")
    assert main(["report", str(tmp_path / "s"), "-o", str(tmp_path / "mine.html")]) == 1
    assert "not a ribpath report" in capsys.readouterr().err
    out = tmp_path / "r.html"
    assert main(["report", str(tmp_path / "s"), "-o", str(out)]) == 0
    assert main(["report", str(tmp_path / "s"), "-o", str(out)]) == 0  # its own report
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".r.html")]


def test_a_second_writer_into_one_folder_refuses_and_a_stale_lock_is_taken(tmp_path) -> None:
    target = tmp_path / "t"
    holder = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(30)"])
    try:
        lock_path(target).write_text(f"{holder.pid}\n")
        with pytest.raises(SceneError, match=f"pid {holder.pid}"), claim(target):
            pass
    finally:
        holder.kill()
        holder.wait()
    with claim(target):  # its process is gone: the lock is taken over
        assert lock_path(target).read_text().strip() == str(os.getpid())
    assert not lock_path(target).exists()


def test_a_killed_save_leaves_nothing_after_the_next_one(tmp_path) -> None:
    target = tmp_path / "t"
    stale = tmp_path / ".t.tmp-999999999-deadbeef"
    stale.mkdir()
    (stale / "big.bin").write_bytes(b"x" * 1000)
    _scene(tmp_path).save(target)
    assert not stale.exists()
    assert [p.name for p in tmp_path.iterdir() if p.name.startswith(".t.")] == []


def test_sigterm_during_a_write_cleans_up(tmp_path) -> None:
    out = tmp_path / "p"
    cmd = [sys.executable, "-m", "ribpath.cli", "phantom", "patient", "--seed", "5", "-o", str(out)]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    time.sleep(6)
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=60)
    # once the command runs it cleans up and says so; a machine slow enough to be still
    # importing the plugins at 6 s gets the default exit, with nothing written yet
    assert proc.returncode in (130, -signal.SIGTERM), err
    if proc.returncode == 130:
        assert "interrupted" in err
    assert not out.exists()
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".p.")]


def test_validate_says_a_stopped_run_is_incomplete(tmp_path, capsys) -> None:
    scene = _scene(tmp_path)
    scene.meta["run"] = {"planned": ["a", "b", "c"], "done": ["a"]}
    scene.save(tmp_path / "s")
    assert main(["validate", str(tmp_path / "s")]) == 1
    said = capsys.readouterr().out
    assert "incomplete" in said and "after step 'a'" in said and "1 of 3" in said
