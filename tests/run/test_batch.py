"""Headless batch capture: jobs file validation, two takes with one interrupted and resumed,
a process pool, and the summary."""

import csv
import json

import pytest

pytestmark = pytest.mark.slow  # end to end on the real demo video

pytest.importorskip("bpy")

from challencap_blender.batch import load_jobs, run_batch  # noqa: E402
from challencap_blender.cli import main  # noqa: E402
from challencap_blender.core.pipeline.demo import demo_clip  # noqa: E402

OUTPUTS = ("motion.npz", "overlay.mp4", "capture.blend", "capture.fbx", "capture.glb", "capture.bvh", "take.json")


def _jobs(tmp_path, body: str):
    path = tmp_path / "jobs.toml"
    path.write_text(body)
    return path


def test_jobs_file_errors_are_clear(tmp_path):
    video, _ = demo_clip()
    with pytest.raises(ValueError, match="unknown option.*fps"):
        load_jobs(_jobs(tmp_path, f'[[take]]\nvideo = "{video}"\nfps = 3\n'))
    with pytest.raises(FileNotFoundError, match="does not exist"):
        load_jobs(_jobs(tmp_path, '[[take]]\nvideo = "nope.mp4"\n'))
    with pytest.raises(ValueError, match="no takes"):
        load_jobs(_jobs(tmp_path, 'out = "x"\n'))
    with pytest.raises(ValueError, match="distinct names"):
        load_jobs(_jobs(tmp_path, f'[[take]]\nvideo = "{video}"\n[[take]]\nvideo = "{video}"\n'))
    assert main(["bake", "--jobs", str(tmp_path / "missing.toml")]) == 2


def test_two_takes_one_interrupted_then_resumed(tmp_path):
    video, _ = demo_clip()
    jobs = _jobs(
        tmp_path,
        f'''out = "captures"
[defaults]
fov = 35.0
stages = "init"
[[take]]
video = "{video}"
name = "first"
frames = "40:45"
[[take]]
video = "{video}"
name = "second"
frames = "45:50"
''',
    )
    batch = load_jobs(jobs)
    rows = run_batch(batch, limit=1, log=lambda m: None)  # the run stops after one take
    assert [r["status"] for r in rows] == ["done", "pending"]
    out = tmp_path / "captures"
    assert all((out / "first" / name).is_file() for name in OUTPUTS)
    # what an interrupted take leaves behind: a partial file and no take.json
    (out / "second").mkdir()
    (out / "second" / "capture.part.fbx").write_bytes(b"half")
    assert main(["bake", "--jobs", str(jobs)]) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert [r["status"] for r in summary] == ["skipped (done before)", "done"]
    assert all((out / "second" / name).is_file() for name in OUTPUTS)
    assert not list((out / "second").glob("*.part*"))  # the stale partial file was replaced
    with (out / "summary.csv").open() as f:
        table = list(csv.DictReader(f))
    assert [r["take"] for r in table] == ["first", "second"]
    assert 0 < float(table[1]["median_reprojection_px"]) < 20 and int(table[1]["frames"]) == 5
    # everything again, two takes at once in a process pool
    rows = run_batch(load_jobs(jobs), workers=2, force=True, log=lambda m: None)
    assert [r["status"] for r in rows] == ["done", "done"], [r["error"] for r in rows]
