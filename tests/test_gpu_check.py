"""scripts/gpu_check.sh --dry-run end to end on the CPU, what it writes, and the wheel list it installs from.

The dry run goes through every part of the GPU check (the wheel install and requirement check, the GPU table,
the loader comparison, torch.compile, two training runs through train.py, the report and its cost plan) at tiny
sizes, so a change that breaks a part, or a file that a lent machine would send back, fails here.
"""

from __future__ import annotations

import importlib.util
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from geo_transfer.run.plan import main as plan_main

ROOT = Path(__file__).resolve().parents[1]
OUT_FILES = {"throughput.json", "loaders.json", "compile.json", "gpu_check.json", "gpu_check.md", "gpu_check.log"}


def load(path: Path):
    """A script of the tree as a module (registered first: its dataclasses look their module up)."""
    spec = importlib.util.spec_from_file_location(f"_gpu_check_{path.stem}", path)
    mod = sys.modules[spec.name] = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


wheels = load(ROOT / "scripts" / "gpu_wheels.py")
report = load(ROOT / "benchmarks" / "gpu_report.py")


def gpu_check(out: Path, *args: str, timeout: int = 1500) -> subprocess.CompletedProcess:
    env = {**os.environ, "PYTHON": sys.executable, "HF_HUB_OFFLINE": "1"}
    env.pop("OUT", None)
    return subprocess.run(["bash", str(ROOT / "scripts" / "gpu_check.sh"), "--dry-run", "--out", str(out), *args],
                          capture_output=True, text=True, env=env, timeout=timeout, cwd=ROOT)


@pytest.fixture(scope="module")
def dry_run(tmp_path_factory):
    """One dry run, with this tree's own wheel carried and installed as on a lent machine."""
    tmp = tmp_path_factory.mktemp("gpu_check")
    (tmp / "wheels").mkdir()
    wheels.build_project_wheel(tmp / "wheels")
    proc = gpu_check(tmp / "out", "--wheels", str(tmp / "wheels"))
    assert proc.returncode == 0, (proc.stdout + proc.stderr)[-6000:]
    summary = json.loads((tmp / "out" / "gpu_check.json").read_text())
    return tmp / "out", summary, proc.stdout


def test_every_part_passes_and_only_files_that_come_back_are_written(dry_run):
    out, summary, stdout = dry_run
    assert {p.name for p in out.iterdir()} == OUT_FILES
    assert [(p["name"], p["status"]) for p in summary["parts"]] == [
        (name, "ok") for name in ("env", "table", "loaders", "compile", "smoke")]
    assert all(0 < p["elapsed_s"] <= p["budget_s"] for p in summary["parts"])
    assert summary["problems"] == []
    log = (out / "gpu_check.log").read_text()
    for name in ("env", "table", "loaders", "compile", "smoke", "report"):
        assert f"== {name}: ok after" in log
    assert "gpu_check passed" in stdout and "gpu_check passed" in log


def test_the_carried_wheel_is_installed_and_matches_the_tree(dry_run):
    _, summary, _ = dry_run
    env = summary["env"]
    assert env["versions"]["geo-transfer"] == "0.1.0"
    assert env["project_wheel_matches_tree"] is True and env["problems"] == []
    assert env["versions"]["hydra-core"] and env["versions"]["open-clip-torch"]


def test_gpu_table_rows_and_what_the_plan_reads(dry_run, capsys):
    out, _, _ = dry_run
    table = json.loads((out / "throughput.json").read_text())
    assert table["complete"] and table["matmul_dtype"] == "float32" and table["matmul_flops_per_s"] > 0
    assert [(r["backbone"], r["batch"], r["compiled"]) for r in table["rows"]] == [
        ("tiny_resnet", 2, False), ("tiny_vit", 2, False)]
    for r in table["rows"]:
        # A training step is a forward and a backward pass (about twice the forward) of more than the backbone.
        assert r["train_flops_per_pair"] > 2 * r["backbone_fwd_flops_per_pair"] > 0
        assert r["flop_bound_pairs_per_s"] == table["matmul_flops_per_s"] / r["train_flops_per_pair"]
        assert r["achieved_over_bound"] == r["step_pairs_per_s"] / r["flop_bound_pairs_per_s"]
        assert r["first_step_s"] > 0 and r["channels_last"] == (r["backbone"] == "tiny_resnet")
    pace = table["pairs_per_s"]  # at the largest batch: the slower of step and loader
    assert table["batch_for_pairs_per_s"] == 2
    assert pace == {r["backbone"]: min(r["step_pairs_per_s"], r["loader_pairs_per_s"]) for r in table["rows"]}

    assert plan_main(["plan", "experiment=kitti_grid", "protocol=ours", "backbone=tiny_vit", "data.ratio=null",
                      "data.n=32", "data.split=0",
                      "--throughput", str(out / "throughput.json")]) == 0
    assert f"{4000 * 8 / pace['tiny_vit'] / 3600:.1f} GPU-hours of training" in capsys.readouterr().out


def test_compile_part_measures_eager_then_compiled(dry_run):
    out, _, _ = dry_run
    t = json.loads((out / "compile.json").read_text())
    assert t["compile_backend"] == "eager" and t["complete"]
    eager, compiled = t["rows"]
    assert (eager["backbone"], eager["batch"], eager["compiled"]) == ("tiny_resnet", 2, False)
    assert (compiled["backbone"], compiled["batch"], compiled["compiled"]) == ("tiny_resnet", 2, True)
    # The same network either way: FLOPs are counted once, on the eager model.
    assert compiled["train_flops_per_pair"] == eager["train_flops_per_pair"]
    assert t["pairs_per_s"] == {"tiny_resnet": min(eager["step_pairs_per_s"], eager["loader_pairs_per_s"])}


def test_loader_part_compares_both_paths_for_both_tasks(dry_run):
    out, _, _ = dry_run
    cases = {c["case"]: c for c in json.loads((out / "loaders.json").read_text())["cases"]}
    assert set(cases) == {"rigid, data=sample", "fmatrix, planar scenes"}  # no KITTI slice travels
    for c in cases.values():
        assert c["workers"] == 1 and c["batch"] == 2
        assert c["ratio"] == c["device_pairs_per_s"] / c["worker_pairs_per_s"]
        assert min(c["worker_pairs_per_s"], c["render_pairs_per_s"], c["one_batch_epoch_device_s"]) > 0


def test_smoke_runs_train_both_tasks_to_finite_metrics(dry_run):
    _, summary, _ = dry_run
    runs = {r["task"]: r for r in summary["smoke"]}
    assert set(runs) == {"rigid", "fmatrix"}
    assert set(runs["rigid"]["test"]) >= {"shift_l2_px", "angle_mae_deg"} and runs["rigid"]["baselines"] == ["zero"]
    assert set(runs["fmatrix"]["test"]) >= {"sed", "ad"} and runs["fmatrix"]["baselines"] == ["constant", "gt"]
    assert all(r["backbone"] == "tiny_resnet" and r["val_best"] for r in runs.values())


def test_markdown_and_cost_plan_come_from_the_json(dry_run, tmp_path):
    out, summary, _ = dry_run
    md = (out / "gpu_check.md").read_text()
    table = summary["table"]
    for r in table["rows"]:
        assert f"| {r['backbone']} | {r['batch']} | eager | {r['step_pairs_per_s']:,.1f} |" in md
    # mini_study: 8 jobs per tiny backbone of 8 steps at batch 4, each at its backbone's pace (pairs/s).
    (plan,) = summary["plan"]
    pace = table["pairs_per_s"]
    hours = sum(8 * 8 * 4 / pace[b] / 3600 for b in ("tiny_resnet", "tiny_vit"))
    assert (plan["grid"], plan["jobs"], plan["steps"]) == ("mini_study", 16, 128)
    assert plan["gpu_hours"] == pytest.approx(hours) and plan["no_throughput"] == []
    assert f"| `mini_study` | - | 16 | 128 | {hours:.1f} | - |" in md

    # The README's block, from the files that come back, leaving the rest of the file as it was.
    readme = tmp_path / "README.md"
    readme.write_text(f"before\n{report.BEGIN}\nold table\n{report.END}\nafter\n")
    assert report.main([str(out), "--update", str(readme), "--grids", "mini_study",
                        "--variant", "trainer.max_steps=8", "--variant", "trainer.max_steps=16"]) == 0
    text = readme.read_text()
    assert text.startswith(f"before\n{report.BEGIN}\n**GPU table**") and text.endswith(f"{report.END}\nafter\n")
    assert "old table" not in text and f"| tiny_vit | 2 | eager | {table['rows'][1]['step_pairs_per_s']:,.1f} |" in text
    assert "| `mini_study` | trainer.max_steps=8 | 16 | 128 |" in text
    assert "| `mini_study` | trainer.max_steps=16 | 16 | 256 |" in text


def test_the_performance_doc_holds_one_gpu_table_block():
    text = (ROOT / "docs" / "performance.md").read_text()
    assert text.count(report.BEGIN) == 1 and text.count(report.END) == 1
    assert text.index(report.BEGIN) < text.index(report.END)


def test_a_part_over_its_budget_is_stopped_and_the_check_fails(tmp_path):
    (tmp_path / "wheels").mkdir()
    proc = gpu_check(tmp_path / "out", "--wheels", str(tmp_path / "wheels"), "--only", "smoke", "--budget", "smoke=5",
                     timeout=600)
    assert proc.returncode == 1, (proc.stdout + proc.stderr)[-4000:]
    assert "gpu_check FAILED: smoke: timed out" in proc.stdout  # the script's stderr goes to its log and stdout
    parts = {p["name"]: p for p in json.loads((tmp_path / "out" / "gpu_check.json").read_text())["parts"]}
    assert list(parts) == ["env", "smoke"] and parts["env"]["status"] == "ok"
    assert parts["smoke"]["status"] == "timed out" and parts["smoke"]["budget_s"] == 5
    assert parts["smoke"]["elapsed_s"] < 5 + 10 + 5  # the budget, timeout's grace before SIGKILL, and slack


def test_bad_arguments_say_what_was_expected(tmp_path):
    proc = gpu_check(tmp_path / "out", "--budget", "smoke")
    assert proc.returncode == 2 and "error: --budget expects PART=SECONDS, got 'smoke'" in proc.stderr
    proc = gpu_check(tmp_path / "out", "--only", "tabel")
    assert proc.returncode == 2 and "error: --only: no part 'tabel'" in proc.stderr
    assert not (tmp_path / "out").exists()  # stopped before anything was written


# --- the wheel list ------------------------------------------------------------------------------------------


def test_the_wheel_list_carries_nothing_the_machine_has():
    wl = wheels.read_list()
    assert {"hydra-core", "omegaconf", "antlr4-python3-runtime", "open-clip-torch", "ftfy", "wcwidth", "submitit",
            "hydra-submitit-launcher"} <= set(wl.carry)
    assert not set(wl.carry) & set(wl.machine) and "torch" in wl.machine and "torch" not in wl.pins()
    # Every requirement of this project is carried, on the machine, or skipped with a reason.
    from packaging.utils import canonicalize_name

    covered = set(wl.pins()) | set(wl.machine) | set(wl.skip)
    assert {canonicalize_name(r.name) for r in wheels.project_requirements()} <= covered
    pin, need = wl.fallback["timm"]
    assert need.specifier.contains(next(iter(pin.specifier)).version)


@pytest.mark.parametrize("section, line, message", [
    ("carry", "hydra-core>=1.3", "'hydra-core>=1.3' is not NAME==VERSION"),
    ("carry", "torch==2.11.0", "torch in [carry] would shadow the machine's own"),
    ("fallback", "timm==1.0.29 timm>=1.0.30", "the carried timm==1.0.29 does not meet timm>=1.0.30"),
    ("fallback", "timm==1.0.31", "expected NAME==VERSION SPEC"),
    ("skip", "kornia", "say why kornia is neither on the machine nor carried"),
    ("target", "pyhton = 3.12", "expected python|implementation|platforms|limit_mib = value"),
    ("nonsense", "", "unknown section [nonsense]"),
])
def test_a_malformed_wheel_list_names_its_line(tmp_path, section, line, message):
    path = tmp_path / "wheels.txt"
    path.write_text(f"[target]\nplatforms = manylinux2014_x86_64\n[machine]\ntorch 2.11.0\n[{section}]\n{line}\n")
    with pytest.raises(wheels.ListError) as e:
        wheels.read_list(path)
    assert str(e.value).startswith(f"{path}") and message in str(e.value)


def test_verify_finds_a_wheel_set_that_would_not_work(tmp_path):
    from packaging.requirements import Requirement
    from packaging.version import Version

    path = tmp_path / "wheels.txt"
    path.write_text("[target]\nplatforms = manylinux2014_x86_64\n[carry]\nfoo==1.0\n[machine]\ntorch 2.11.0\n")
    wl = wheels.read_list(path)

    def wheel(name, version, *requires):
        return wheels.Wheel(Path(f"{name}-{version}-py3-none-any.whl"), name, Version(version), True,
                            tuple(Requirement(r) for r in requires))

    problems = wheels.verify(wl, [wheel("foo", "1.0", "torch>=2.12", "bar", 'baz; python_version < "3.9"',
                                        'qux; extra == "test"'), wheel("foo", "1.1")])
    assert "foo: 2 wheels (foo-1.0-py3-none-any.whl, foo-1.1-py3-none-any.whl); keep one" in problems
    assert "foo-1.0-py3-none-any.whl needs torch>=2.12, the machine has 2.11.0" in problems
    assert "foo-1.0-py3-none-any.whl needs bar: neither carried nor on the machine" in problems
    assert "geo_transfer: no wheel of this project" in problems
    assert not any("baz" in p or "qux" in p for p in problems)  # markers for another Python, and extras


def test_read_wheel_sees_name_version_and_requirements(dry_run):
    out, _, _ = dry_run
    (built,) = (out.parent / "wheels").glob("geo_transfer-*.whl")
    w = wheels.read_wheel(built)
    assert (w.name, str(w.version), w.pure) == ("geo-transfer", "0.1.0", True)
    runtime = wheels.needed(w.requires, wheels.read_list().marker_env())  # the dev extra's left out
    assert {r.name for r in runtime} == {r.name for r in wheels.project_requirements()}


def test_a_fallback_is_installed_only_where_the_machine_falls_short(tmp_path):
    from importlib.metadata import version

    from packaging.version import Version

    have = version("timm")
    path = tmp_path / "wheels.txt"
    timm = wheels.Wheel(Path("timm-99.0-py3-none-any.whl"), "timm", Version("99.0"), True, ())
    for need, installed in ((f"timm>={have}", False), ("timm>=99.0", True)):
        path.write_text(f"[target]\nplatforms = manylinux2014_x86_64\n[fallback]\ntimm==99.0 {need}\n")
        chosen, (note,) = wheels.choose(wheels.read_list(path), [timm])
        assert (chosen == [timm]) == installed
        assert note.startswith(f"timm-99.0-py3-none-any.whl: {'installed' if installed else 'not installed'}")
        assert f"timm {have}" in note or f"timm is {have}" in note
