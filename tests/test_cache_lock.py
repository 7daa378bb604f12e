"""The build lock of the correspondence cache: concurrent runs on one group match each pair once, a waiter takes
over from a builder that died, and one that waits for a builder showing no progress stops with a clear error."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from test_correspondences import F_RECTIFIED, write_pair

from geo_transfer.data.pairs.build_lock import BuildLock
from geo_transfer.errors import DataError

# A run in a child process: it counts every call of match_pair in a shared log (one line per pair matched,
# independent of the cache's own counters), slowed down so that the two runs overlap, and starts when `go` appears.
CHILD = r"""
import json, logging, os, sys, time
from pathlib import Path
import numpy as np
import geo_transfer.data.pairs.correspondences as c

logging.basicConfig(level=logging.INFO, format="%(message)s")
cache_dir, spec, go, calls, delay = sys.argv[1:6]
original = c.match_pair

def counted(request, *args, **kwargs):
    with open(calls, "a") as f:
        f.write(f"{os.getpid()} {request.file1}\n")
    time.sleep(float(delay))
    return original(request, *args, **kwargs)

c.match_pair = counted
reqs = [c.PointRequest(r["group"], r["file1"], r["file2"], np.array(r["F"]), tuple(r["wh"]), tuple(r["wh"]))
        for r in json.loads(Path(spec).read_text())]
print("ready", flush=True)
while not Path(go).exists():
    time.sleep(0.005)
cache = c.CorrespondenceCache(cache_dir, "toy", c.CorrespondenceConfig(threads=1), 256, {"pairing": "stereo"})
points = cache.get(reqs)
print(json.dumps({"computed": cache.computed, "loaded": cache.loaded, "points": [len(p[0]) for p in points]}))
"""


def _spec(tmp_path: Path, n: int) -> Path:
    pairs = []
    for i in range(n):
        f1, f2 = write_pair(tmp_path, f"p{i}", seed=i)
        pairs.append({"group": "seq", "file1": f1, "file2": f2, "F": F_RECTIFIED.tolist(), "wh": [320, 120]})
    spec = tmp_path / "requests.json"
    spec.write_text(json.dumps(pairs))
    return spec


def _start(tmp_path: Path, spec: Path, delay: float) -> subprocess.Popen:
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    proc = subprocess.Popen(
        [sys.executable, "-c", CHILD, str(tmp_path / "cache"), str(spec), str(tmp_path / "go"),
         str(tmp_path / "calls.log"), str(delay)],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    assert proc.stdout.readline().strip() == "ready"
    return proc


def _calls(tmp_path: Path) -> list[str]:
    log = tmp_path / "calls.log"
    return log.read_text().splitlines() if log.exists() else []


def test_two_runs_on_one_empty_group_match_each_pair_once(tmp_path):
    spec = _spec(tmp_path, 6)
    procs = [_start(tmp_path, spec, delay=0.25) for _ in range(2)]
    (tmp_path / "go").touch()
    outs = [p.communicate(timeout=120) for p in procs]
    assert all(p.returncode == 0 for p in procs), [err for _, err in outs]
    results = [json.loads(out.strip().splitlines()[-1]) for out, _ in outs]
    calls = _calls(tmp_path)
    # six pairs, six calls of match_pair over both processes, each pair once
    assert len(calls) == 6 and len({c.split()[1] for c in calls}) == 6
    assert len({c.split()[0] for c in calls}) == 1  # all by the one builder
    assert sorted(r["computed"] for r in results) == [0, 6]
    waiter = next(i for i, r in enumerate(results) if r["computed"] == 0)
    assert results[waiter]["loaded"] == 6
    assert "waiting for the correspondence cache" in outs[waiter][1]  # it did wait, rather than come late
    assert results[0]["points"] == results[1]["points"] and min(results[0]["points"]) > 20


def test_a_waiter_takes_over_from_a_builder_that_died(tmp_path):
    spec = _spec(tmp_path, 4)
    builder = _start(tmp_path, spec, delay=60.0)  # it is killed while it matches its first pair
    (tmp_path / "go").touch()
    deadline = time.monotonic() + 60
    while not _calls(tmp_path):  # the builder holds the lock and is matching its first pair
        assert time.monotonic() < deadline
        time.sleep(0.02)
    (tmp_path / "go").unlink()
    waiter = _start(tmp_path, spec, delay=0.0)
    (tmp_path / "go").touch()
    time.sleep(0.5)  # the waiter is now waiting for the builder's lock
    builder.send_signal(signal.SIGKILL)
    builder.communicate(timeout=30)
    out, err = waiter.communicate(timeout=120)
    assert waiter.returncode == 0, err
    result = json.loads(out.strip().splitlines()[-1])
    assert result["computed"] == 4 and result["loaded"] == 0  # the dead builder had written nothing
    assert f"pid {builder.pid}" in err and "ended before it finished" in err
    assert not list((tmp_path / "cache" / "correspondences").glob("*.tmp"))


def test_a_waiter_gives_up_on_a_builder_without_progress(tmp_path):
    path = tmp_path / ".group.npz.lock"
    holder = BuildLock(path, 600, "group")
    with holder:  # held (by this process, through another open file), and it never beats
        start = time.monotonic()
        with pytest.raises(DataError, match=rf"pid {os.getpid()} on .* no progress for \d+ s.*delete the lock file"):
            with BuildLock(path, 0.6, "the group"):
                pass
        assert 0.6 <= time.monotonic() - start < 10
    with BuildLock(path, 0.6, "the group") as again:  # released cleanly: no record is left, no warning
        assert again.waited_s < 1
    assert path.read_text() == ""
