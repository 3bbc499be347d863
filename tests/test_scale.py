"""Beyond one machine: generation on a real Dask cluster on loopback, and tar shards.

The cluster is real: a ``dask scheduler`` and two ``dask worker`` processes started here.
"""

from __future__ import annotations

import json
import os
import pickle
import shutil
import signal
import subprocess
import sys
import tarfile
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from teeter.cli import main
from teeter.data.dataset import (
    DatasetError,
    GenerateConfig,
    SceneTask,
    generate,
    load_index,
    make_scene,
    ordered_results,
)
from teeter.data.shards import iter_shards, shard_paths, write_shards

distributed = pytest.importorskip("distributed", reason="needs dask[distributed]")

GROUPS = ("4B-2D-Uni", "4B-3D-Uni")
SMALL = GenerateConfig(groups=GROUPS, per_group=6, size=32, seed=5, mask=True)
DASK = str(Path(sys.executable).parent / "dask")
if not Path(DASK).exists():
    DASK = shutil.which("dask") or DASK


class Cluster:
    """A scheduler and ``n`` single-thread workers on 127.0.0.1, each its own process."""

    def __init__(self, tmp: Path, n: int = 2) -> None:
        self.tmp = tmp
        tmp.mkdir(parents=True, exist_ok=True)
        self.logs: list = []
        self.workers: dict[str, subprocess.Popen] = {}
        file = tmp / "scheduler.json"
        self.scheduler = self._spawn(
            "scheduler", "--host", "127.0.0.1", "--port", "0", "--no-dashboard", "--scheduler-file", str(file)
        )
        try:
            self.address = self._wait_address(file)
            for k in range(n):
                args = ["--nthreads", "1", "--no-nanny", "--no-dashboard", "--death-timeout", "60"]
                self.workers[f"w{k}"] = self._spawn("worker", self.address, *args, "--name", f"w{k}")
            if n:
                with distributed.Client(self.address, timeout="30s") as client:
                    client.wait_for_workers(n, timeout=120)
        except BaseException:
            self.close()
            raise

    def _spawn(self, *args: str) -> subprocess.Popen:
        log = (self.tmp / f"{args[0]}-{len(self.logs)}.log").open("wb")
        self.logs.append(log)
        return subprocess.Popen([DASK, *args], stdout=log, stderr=subprocess.STDOUT)

    def _wait_address(self, file: Path) -> str:
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline:
            if file.exists():
                try:
                    return json.loads(file.read_text())["address"]
                except (json.JSONDecodeError, KeyError):
                    pass
            if self.scheduler.poll() is not None:
                raise RuntimeError("dask scheduler exited at start-up")
            time.sleep(0.1)
        raise RuntimeError("dask scheduler did not start")

    def close(self) -> None:
        for group in (list(self.workers.values()), [self.scheduler]):
            for proc in group:
                if proc.poll() is None:
                    proc.terminate()
            for proc in group:
                try:
                    proc.wait(timeout=5)
                except subprocess.TimeoutExpired:
                    proc.kill()
                    proc.wait()
        for log in self.logs:
            log.close()


@pytest.fixture(scope="module")
def cluster(tmp_path_factory):
    c = Cluster(tmp_path_factory.mktemp("cluster"))
    yield c
    c.close()


@pytest.fixture(scope="module")
def local(tmp_path_factory):
    """The reference: the same dataset made in this process."""
    out = tmp_path_factory.mktemp("local")
    generate(out, SMALL, workers=1, progress=False)
    return out


def files(folder: Path) -> dict[str, bytes]:
    """Every image and mask, and the index, as bytes."""
    out = {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*.png"))}
    out["index.parquet"] = (folder / "index.parquet").read_bytes()
    return out


def assert_complete(folder: Path) -> None:
    """Every group has its scenes once, and each ledger has every candidate exactly once, in order."""
    df = load_index(folder)
    assert df["scene_id"].is_unique and len(df) == SMALL.per_group * len(GROUPS)
    for g in GROUPS:
        lines = (folder / "work" / f"{g}.jsonl").read_text().splitlines()
        assert [json.loads(line)["index"] for line in lines] == list(range(len(lines)))


@pytest.mark.cluster
@pytest.mark.slow
def test_generate_on_dask_cluster_equals_local_run_byte_for_byte(cluster, local, tmp_path):
    out = tmp_path / "dask"
    args = ["generate", "--out", str(out), "--groups", ",".join(GROUPS), "--per-group", "6", "--size", "32"]
    args += ["--seed", "5", "--mask", "--workers", "2", "--quiet", "--scheduler", cluster.address]
    assert main(args) == 0
    with pytest.raises(ValueError, match="No clients"):
        distributed.client.default_client()  # cmd_generate closed the client it opened
    theirs, ours = files(out), files(local)
    assert sorted(theirs) == sorted(ours)
    assert any(k.startswith("masks/") for k in ours)
    for name in ours:
        assert theirs[name] == ours[name], name
    assert_complete(out)


@pytest.mark.cluster
def test_results_stream_with_at_most_a_window_in_flight(cluster):
    window = 3
    submitted = []
    with distributed.Client(cluster.address, timeout="30s") as client:

        def submit(task):
            submitted.append(task.index)
            return client.submit(make_scene, task)

        def endless():
            k = 0
            while True:
                yield SceneTask("4B-2D-Uni", k, 1, 16, False, 0, SMALL.tower, SMALL.physics)
                k += 1

        seen = []
        for outcome in ordered_results(submit, endless(), window):
            seen.append(outcome.index)
            assert len(submitted) - len(seen) <= window - 1
            if len(seen) == 2 * window:
                break
        assert seen == list(range(2 * window))


@pytest.mark.cluster
@pytest.mark.slow
def test_killing_a_worker_mid_run_loses_and_duplicates_nothing(local, tmp_path):
    c = Cluster(tmp_path / "c", n=2)
    out = tmp_path / "killed"
    try:
        with distributed.Client(c.address, timeout="30s") as client:
            errors: list[BaseException] = []

            def run() -> None:
                try:
                    generate(out, SMALL, workers=2, executor=client, progress=False)
                except BaseException as e:  # noqa: BLE001 - handed to the test thread
                    errors.append(e)

            thread = threading.Thread(target=run)
            thread.start()
            victim = c.workers["w0"]
            deadline = time.monotonic() + 120
            busy = False
            while time.monotonic() < deadline and thread.is_alive():
                addr = {w["name"]: a for a, w in client.scheduler_info()["workers"].items()}.get("w0")
                ledger = out / "work" / f"{GROUPS[0]}.jsonl"
                started = ledger.exists() and ledger.stat().st_size > 0
                busy = bool(addr and client.processing(workers=[addr]).get(addr))
                if started and busy:
                    break
                time.sleep(0.05)
            assert busy, "the worker to be killed never held a task"
            os.kill(victim.pid, signal.SIGKILL)
            thread.join(timeout=300)
            assert not thread.is_alive() and not errors, errors
            assert victim.wait(timeout=10) == -signal.SIGKILL
            assert [w["name"] for w in client.scheduler_info()["workers"].values()] == ["w1"]
    finally:
        c.close()
    assert_complete(out)
    theirs, ours = files(out), files(local)
    assert sorted(theirs) == sorted(ours)
    assert all(theirs[name] == ours[name] for name in ours)


def generate_cli(out: Path, address: str, *extra: str) -> list[str]:
    """``teeter generate`` of :data:`SMALL`'s groups on the scheduler at ``address``, as a command."""
    args = ["generate", "--out", str(out), "--groups", ",".join(GROUPS), "--size", "32", "--quiet"]
    return [sys.executable, "-m", "teeter", *args, "--scheduler", address, *extra]


def run_bounded(argv: list[str]) -> subprocess.CompletedProcess:
    """Run ``argv`` to its end; the timeout guards against a hang, far above what it should take."""
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(sys.path)}
    return subprocess.run(argv, env=env, capture_output=True, text=True, timeout=240)


@pytest.mark.cluster
@pytest.mark.slow
def test_a_scheduler_address_where_no_dask_listens_is_one_line_within_the_timeout(tmp_path):
    """A listener that accepts and says nothing, an HTTP server, a closed port and a malformed
    address: each is one line and exit 2, and nothing is written."""
    import http.server
    import socket

    silent = socket.create_server(("127.0.0.1", 0))
    held: list[socket.socket] = []
    web = http.server.ThreadingHTTPServer(("127.0.0.1", 0), http.server.SimpleHTTPRequestHandler)
    threading.Thread(target=lambda: held.extend(silent.accept() for _ in range(8)), daemon=True).start()
    threading.Thread(target=web.serve_forever, daemon=True).start()
    closed = socket.create_server(("127.0.0.1", 0))
    closed_port = closed.getsockname()[1]
    closed.close()
    try:
        for address, says in [
            (f"tcp://127.0.0.1:{silent.getsockname()[1]}", "no Dask scheduler answered at"),
            (f"tcp://127.0.0.1:{web.server_address[1]}", "no Dask scheduler answered at"),
            (f"tcp://127.0.0.1:{closed_port}", "cannot reach a Dask scheduler at"),
            ("tcp://127.0.0.1:", "cannot reach a Dask scheduler at"),
        ]:
            out = tmp_path / "out"
            done = run_bounded(generate_cli(out, address, "--per-group", "2", "--scheduler-timeout", "3"))
            assert done.returncode == 2, (address, done.stderr)
            err = done.stderr
            assert err.count("\n") == 1 and says in err and address in err, err
            assert not out.exists()
    finally:
        web.shutdown()
        web.server_close()
        silent.close()
        for conn, _ in held:
            conn.close()


@pytest.mark.cluster
@pytest.mark.slow
def test_a_scheduler_without_workers_is_one_line_naming_it_after_the_timeout(tmp_path):
    c = Cluster(tmp_path / "c", n=0)
    out = tmp_path / "out"
    try:
        done = run_bounded(generate_cli(out, c.address, "--per-group", "2", "--scheduler-timeout", "2"))
    finally:
        c.close()
    assert done.returncode == 2, done.stderr
    assert done.stderr == (
        f"teeter generate: error: the Dask scheduler at {c.address} has no workers (waited 2 s); "
        f"start one with: dask worker {c.address}\n"
    )
    assert not out.exists()


@pytest.mark.cluster
@pytest.mark.slow
def test_a_scheduler_killed_mid_run_is_one_line_and_keeps_the_scenes_made(tmp_path):
    c = Cluster(tmp_path / "c", n=1)
    out = tmp_path / "out"
    ledger = out / "work" / f"{GROUPS[0]}.jsonl"
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(sys.path)}
    proc = subprocess.Popen(
        generate_cli(out, c.address, "--per-group", "200"), env=env, stderr=subprocess.PIPE, text=True
    )
    try:
        deadline = time.monotonic() + 120
        while proc.poll() is None and time.monotonic() < deadline:
            if ledger.exists() and ledger.stat().st_size > 0:
                break
            time.sleep(0.05)
        assert proc.poll() is None, "generate ended before the scheduler could be killed"
        os.kill(c.scheduler.pid, signal.SIGKILL)
        _, err = proc.communicate(timeout=240)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
        c.close()
    assert proc.returncode == 2, err
    assert err.count("\n") == 1 and f"lost the Dask scheduler at {c.address} mid-run" in err, err
    assert "rerun the same command to resume" in err
    assert ledger.read_text().splitlines() and not (out / "index.parquet").exists()


@pytest.mark.slow
def test_generate_to_an_fsspec_url_writes_the_local_bytes_and_resumes(local, tmp_path, capsys):
    import fsspec

    url, staging = "memory://teeter-test/generated", tmp_path / "staging"
    index = generate(url, SMALL, workers=1, progress=False, staging=staging)
    assert index == f"{url}/index.parquet"
    fs = fsspec.filesystem("memory")
    theirs = {p.split("/generated/", 1)[1]: fs.cat_file(p) for p in fs.find(url)}
    ours = files(local)
    assert {k for k in theirs if k.endswith(".png")} == {k for k in ours if k.endswith(".png")}
    assert all(theirs[name] == ours[name] for name in ours)
    assert load_index(url).equals(load_index(local))
    # and shards packed from the URL are the shards of the local dataset
    from_url, from_local = (
        write_shards(url, tmp_path / "u", per_shard=5),
        write_shards(local, tmp_path / "l", per_shard=5),
    )
    assert [Path(p).read_bytes() for p in from_url] == [Path(p).read_bytes() for p in from_local]
    # a run killed after some candidates: the staging ledger is cut back and the index is gone
    ledger = staging / "work" / f"{GROUPS[1]}.jsonl"
    ledger.write_bytes(b"".join(ledger.read_bytes().splitlines(keepends=True)[:3]))
    fs.rm_file(f"{url}/index.parquet")
    args = ["--groups", ",".join(GROUPS), "--per-group", "6", "--size", "32", "--seed", "5", "--mask"]
    args += ["--workers", "1", "--quiet"]
    assert main(["generate", "--out", url, "--staging", str(staging), *args]) == 0
    assert "12 scenes" in capsys.readouterr().out
    assert fs.cat_file(f"{url}/index.parquet") == ours["index.parquet"]
    # a bucket wiped behind the ledgers' back: the pictures are made again, not taken on trust
    fs.rm(f"{url}/images", recursive=True)
    fs.rm_file(fs.find(f"{url}/masks")[-1])
    assert main(["generate", "--out", url, "--staging", str(staging), *args]) == 0
    capsys.readouterr()
    theirs = {p.split("/generated/", 1)[1]: fs.cat_file(p) for p in fs.find(url)}
    assert all(theirs[name] == ours[name] for name in ours)
    # one staging folder serves one URL; --staging means nothing for a local --out
    assert main(["generate", "--out", "memory://teeter-test/other", "--staging", str(staging), *args]) == 2
    assert "holds the ledgers of memory://teeter-test/generated" in capsys.readouterr().err
    # a URL claimed by another dataset's run (claimed before its first picture) is refused
    other = [a if a != "5" else "6" for a in args]
    assert main(["generate", "--out", url, "--staging", str(tmp_path / "fresh"), *other]) == 2
    assert "holds a dataset made with other parameters" in capsys.readouterr().err
    assert fs.cat_file(f"{url}/index.parquet") == ours["index.parquet"]
    assert main(["generate", "--out", str(tmp_path / "plain"), "--staging", str(staging), *args]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "--staging is only for an --out URL" in err
    assert not (tmp_path / "plain").exists()
    # (its own staging folder: a default one under ~/.cache may hold an earlier run's claim)
    bad = [
        "generate",
        "--out",
        "nosuchscheme://x/y",
        "--staging",
        str(tmp_path / "nostage"),
        "--per-group",
        "2",
    ]
    assert main([*bad, "--quiet"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "cannot write to nosuchscheme://x/y" in err, err


# --- shards ---------------------------------------------------------------------------------


def test_shards_round_trip_every_scene_with_its_label_image_and_masks(local, tmp_path):
    out = tmp_path / "shards"
    paths = write_shards(local, out, per_shard=5)
    assert [Path(p).name for p in paths] == ["shard-000000.tar", "shard-000001.tar", "shard-000002.tar"]
    with tarfile.open(paths[0]) as tar:
        names = tar.getnames()
    first = load_index(local)["scene_id"].iloc[0]
    assert names[:4] == [f"{first}.png", f"{first}.mask.png", f"{first}.fall.png", f"{first}.json"]
    df = load_index(local).set_index("scene_id")
    back = list(iter_shards(out))
    assert sorted(r["scene_id"] for _, r in back) == sorted(df.index)
    for image, record in back:
        row = df.loc[record["scene_id"]]
        assert record["stable"] == bool(row["stable"]) and record["split"] == row["split"]
        assert record["scene"] == json.loads(row["scene"])
        assert record["final_positions"] == json.loads(row["final_positions"])
        exceeded = [None if np.isnan(t) else t for t in row["first_exceeded"]]
        assert record["first_exceeded"] == exceeded and record["moved"] == list(row["moved"])
        assert np.array_equal(image, np.asarray(Image.open(local / row["image"])))
        assert np.array_equal(record["mask_image"], np.asarray(Image.open(local / row["mask"])))
        assert np.array_equal(record["fall_mask_image"], np.asarray(Image.open(local / row["fall_mask"])))
    manifest = json.loads((out / "shards.json").read_text())
    assert [s["scenes"] for s in manifest["shards"]] == [5, 5, 2] and manifest["scenes"] == 12


def test_shards_are_byte_identical_and_split_disjointly_by_rank(local, tmp_path):
    a = write_shards(local, tmp_path / "a", per_shard=4)
    b = write_shards(local, tmp_path / "b", per_shard=4)
    assert [Path(p).read_bytes() for p in a] == [Path(p).read_bytes() for p in b]
    ids = [
        {r["scene_id"] for _, r in iter_shards(tmp_path / "a", rank=k, world=2, decode=False)} for k in (0, 1)
    ]
    assert ids[0] and ids[1] and not ids[0] & ids[1]
    assert ids[0] | ids[1] == set(load_index(local)["scene_id"])


def test_shards_write_to_and_read_from_an_fsspec_url(local):
    paths = write_shards(local, "memory://teeter-test/shards", per_shard=100, masks=False)
    assert paths == ["memory://teeter-test/shards/shard-000000.tar"]
    back = list(iter_shards("memory://teeter-test/shards", decode=False))
    assert len(back) == 12 and all(img.startswith(b"\x89PNG") and "mask_image" not in r for img, r in back)


def test_shard_stream_gives_every_scene_as_training_prepares_it(local, tmp_path):
    torch = pytest.importorskip("torch")
    from teeter.learn.feeds import ShardStream, decode_image

    write_shards(local, tmp_path / "s", per_shard=4)
    paths = shard_paths(tmp_path / "s")
    df = load_index(local).set_index("scene_id")
    everything = list(ShardStream(paths, size=24, ids=True))
    assert sorted(sid for *_, sid, _ in everything) == sorted(df.index)
    for x, falls, sid, group in everything:
        assert torch.equal(x, decode_image(local / df.loc[sid, "image"], 24)), sid
        assert falls == int(not df.loc[sid, "stable"]) and group == df.loc[sid, "group"]
    train = set(df.index[df["split"] == "train"])
    kw = dict(size=24, split="train", val_fraction=0.5, seed=1, ids=True)
    fit = [sid for *_, sid, _ in ShardStream(paths, part="fit", **kw)]
    val = [sid for *_, sid, _ in ShardStream(paths, part="val", **kw)]
    assert fit and val and not set(fit) & set(val) and set(fit) | set(val) == train
    # the DataLoader's workers split the shards between them and lose nothing
    two = torch.utils.data.DataLoader(ShardStream(paths, size=24), batch_size=None, num_workers=2)
    assert sorted(int(label) for _, label in two) == sorted(int(not v) for v in df["stable"])
    assert pickle.loads(pickle.dumps(ShardStream(paths))).paths == paths


def test_shard_stream_shuffles_by_seed_and_epoch_and_keeps_each_scene_once(local, tmp_path):
    from teeter.learn.feeds import ShardStream

    write_shards(local, tmp_path / "s", per_shard=2)
    stream = ShardStream(shard_paths(tmp_path / "s"), size=16, ids=True, shuffle=True, buffer=3, seed=4)

    def order(epoch: int) -> list[str]:
        stream.set_epoch(epoch)
        return [sid for *_, sid, _ in stream]

    first, again, second = order(0), order(0), order(1)
    assert first == again and sorted(first) == sorted(second) == sorted(load_index(local)["scene_id"])
    assert first != second and first != sorted(first)


def test_shards_mix_the_groups_so_every_shard_holds_each(local, tmp_path):
    write_shards(local, tmp_path / "s", per_shard=4)
    manifest = json.loads((tmp_path / "s" / "shards.json").read_text())
    for shard in manifest["shards"]:
        assert {key.split("/")[0] for key in shard["counts"]} == set(GROUPS), shard
    order = [r["group"] for _, r in iter_shards(tmp_path / "s", decode=False)]
    assert all(a != b for a, b in zip(order, order[1:])) and len(order) == 12


def test_shard_stream_interleaves_shards_so_batches_mix_the_groups(local, tmp_path):
    from teeter.learn.feeds import ShardStream

    write_shards(local, tmp_path / "s", per_shard=6, mix_groups=False)  # one group per shard
    paths = shard_paths(tmp_path / "s")
    groups = [g for *_, g in ShardStream(paths, size=16, ids=True, shuffle=True, buffer=1, interleave=2)]
    assert len(groups) == 12 and all(a != b for a, b in zip(groups, groups[1:]))
    alone = [g for *_, g in ShardStream(paths, size=16, ids=True, shuffle=True, buffer=1, interleave=1)]
    assert sorted(alone) == sorted(groups) and sum(a != b for a, b in zip(alone, alone[1:])) == 1


@pytest.mark.parametrize("workers", [0, 2])
def test_an_epoch_from_shards_is_every_fit_scene_once_in_full_batches(local, tmp_path, workers):
    torch = pytest.importorskip("torch")
    from teeter.learn.feeds import Dist, ShardSource
    from teeter.learn.training import TrainConfig

    write_shards(local, tmp_path / "s", per_shard=2)
    cfg = TrainConfig(data=str(tmp_path / "s"), out="", size=16, batch_size=4, val_fraction=0.2)
    feed = ShardSource(tmp_path / "s").feed(cfg.resolved(), Dist(), torch.device("cpu"), progress=False)
    sizes = [len(x) for x, _ in feed.batches(0)]
    n = feed.counts["fit"]
    assert sizes == [4] * (n // 4) + ([n % 4] if n % 4 else []) and feed.steps == len(sizes)


def test_train_and_evaluate_from_shards(local, tmp_path):
    write_shards(local, tmp_path / "s", per_shard=4, masks=False)
    run = tmp_path / "run"
    args = ["train", "--data", str(tmp_path / "s"), "--out", str(run), "--model", "towernet-s"]
    assert (
        main([*args, "--epochs", "2", "--size", "24", "--batch-size", "4", "--quiet", "--device", "cpu"]) == 0
    )
    df = load_index(local)
    rec = json.loads((run / "config.json").read_text())
    assert rec["data_kind"] == "shards"
    assert rec["counts"]["train_half"] == (df["split"] == "train").sum()
    assert rec["counts"]["fit"] + rec["counts"]["validation"] == rec["counts"]["train_half"]
    preds = __import__("pandas").read_csv(run / "predictions.csv")
    assert sorted(preds["scene_id"]) == sorted(df.loc[df["split"] == "test", "scene_id"])
    truth = df.set_index("scene_id")["stable"]
    assert all(truth[s] == st for s, st in zip(preds["scene_id"], preds["stable"], strict=True))
    assert len(__import__("pandas").read_csv(run / "metrics.csv")) == 2 and (run / "best.pt").exists()


def test_train_from_shards_bad_input_is_one_line_and_exit_2(local, tmp_path, capsys):
    write_shards(local, tmp_path / "s", per_shard=4, masks=False)
    base = ["train", "--data", str(tmp_path / "s"), "--out", str(tmp_path / "r"), "--quiet", "--size", "16"]
    for extra, says in (
        (["--train-groups", "14B-3D-Uni"], "not in these shards"),
        (["--max-train-per-group", "2"], "needs a dataset folder"),
        (["--loader-workers", "-1"], "--loader-workers"),
    ):
        assert main(base + extra) == 2
        err = capsys.readouterr().err.strip()
        assert len(err.splitlines()) == 1 and says in err, err
    assert not (tmp_path / "r" / "last.pt").exists()


DRIVER = """
import sys
from teeter.learn.training import TrainConfig, end_distributed, train

cfg = TrainConfig(data=sys.argv[1], out=sys.argv[2], model="towernet-s", epochs=2, size=16, batch_size=2,
                  device="cpu", val_fraction=0.25)
if sys.argv[3] == "first":
    train(cfg, progress=False, stop_after=1)
else:
    train(cfg, progress=False, resume=sys.argv[3] == "rest")
end_distributed()
"""


@pytest.mark.cluster
@pytest.mark.slow
def test_torchrun_two_processes_on_uneven_shards_step_together_and_resume_exactly(local, tmp_path):
    """Two gloo ranks, each streaming its own shards of unequal size: the same number of steps
    on both, one writer, the validation scenes of one process, and a run stopped after one epoch
    and resumed ends with the weights of a run never stopped."""
    torch = pytest.importorskip("torch")
    from teeter.learn.feeds import in_validation

    write_shards(local, tmp_path / "s", per_shard=5, masks=False)  # shards of 5, 5 and 2 scenes
    driver = tmp_path / "driver.py"
    driver.write_text(DRIVER)
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    for name, how in (("whole", "whole"), ("resumed", "first"), ("resumed", "rest")):
        logs = tmp_path / f"logs-{how}"
        cmd = [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc-per-node", "2"]
        cmd += ["--log-dir", str(logs), "--redirects", "3"]
        cmd += [str(driver), str(tmp_path / "s"), str(tmp_path / name), how]
        done = subprocess.run(cmd, capture_output=True, text=True, timeout=240, env=env)
        ranks = "".join(
            f"--- {p.relative_to(logs)}\n{p.read_text()[-1500:]}" for p in sorted(logs.rglob("std*.log"))
        )
        assert done.returncode == 0, f"{how}: {done.stderr[-1500:]}\n{ranks}"
    rec = json.loads((tmp_path / "whole" / "config.json").read_text())
    assert rec["world_size"] == 2 and rec["data_kind"] == "shards"
    train = load_index(local).query("split == 'train'")
    assert rec["counts"]["validation"] == sum(in_validation(s, 0, 0.25) for s in train["scene_id"])
    # rank 0 reads shards 0 and 2, rank 1 shard 1: the busier rank sets everyone's step count
    ranks = [
        [
            r["scene_id"]
            for _, r in iter_shards(tmp_path / "s", rank=k, world=2, decode=False)
            if r["split"] == "train"
        ]
        for k in (0, 1)
    ]
    fit = [sum(not in_validation(s, 0, 0.25) for s in ids) for ids in ranks]
    assert fit[0] != fit[1] and rec["steps_per_epoch"] == -(-max(fit) // 2)
    assert sorted(p.name for p in (tmp_path / "whole").glob("*.pt")) == ["best.pt", "last.pt"]
    whole, resumed = (torch.load(tmp_path / n / "last.pt", weights_only=True) for n in ("whole", "resumed"))
    timeless = [
        [{k: v for k, v in row.items() if k != "seconds"} for row in r["history"]] for r in (whole, resumed)
    ]
    assert timeless[0] == timeless[1] and len(timeless[0]) == 2
    assert all(torch.equal(whole["model_state"][k], resumed["model_state"][k]) for k in whole["model_state"])


def test_shards_cli_and_bad_input(local, tmp_path, capsys):
    assert main(["shards", str(local), "--out", str(tmp_path / "s"), "--per-shard", "7", "--quiet"]) == 0
    assert len(shard_paths(tmp_path / "s")) == 2
    assert main(["shards", str(tmp_path / "nothing"), "--out", str(tmp_path / "t")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "no index.parquet" in err
    with pytest.raises(SystemExit) as e:
        main(["shards", str(local), "--out", str(tmp_path / "t"), "--per-shard", "0"])
    assert e.value.code == 2
    with pytest.raises(DatasetError, match="no shards.json"):
        list(iter_shards(tmp_path))


# --- issue 15, point 5: shards verify first and pack only pictures that match and decode -------


def damaged_copy(local: Path, tmp_path: Path) -> tuple[Path, list[str]]:
    copy = tmp_path / "data"
    shutil.copytree(local, copy)
    return copy, list(load_index(copy)["image"])


@pytest.mark.parametrize("damage", ["garbage", "truncated", "empty"])
def test_shards_refuse_a_dataset_whose_pictures_changed_size(local, tmp_path, capsys, damage):
    copy, images = damaged_copy(local, tmp_path)
    picture = copy / images[4]
    picture.write_bytes(
        {"garbage": b"not a png" * 50, "truncated": picture.read_bytes()[:40], "empty": b""}[damage]
    )
    assert main(["shards", str(copy), "--out", str(tmp_path / "s"), "--quiet"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and f"does not match its checksums: {images[4]}: " in err
    assert not (tmp_path / "s").exists()


def test_shards_refuse_a_same_size_change_and_leave_the_old_shards_as_they_were(local, tmp_path):
    from teeter.data.verify import VerifyError

    copy, images = damaged_copy(local, tmp_path)
    out = tmp_path / "s"
    write_shards(copy, out, per_shard=4)
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    picture = copy / images[-1]  # packed into the last shard, after the others are made
    data = bytearray(picture.read_bytes())
    data[50] ^= 1
    picture.write_bytes(bytes(data))
    with pytest.raises(VerifyError, match=f"{images[-1]}: contents differ from the SHA-256 in the index"):
        write_shards(copy, out, per_shard=5)
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before
    # a run that succeeds replaces the shards and removes those the new manifest does not list
    picture.write_bytes(bytes(data[:50] + bytes([data[50] ^ 1]) + data[51:]))
    write_shards(copy, out, per_shard=6)
    assert sorted(p.name for p in out.iterdir()) == ["shard-000000.tar", "shard-000001.tar", "shards.json"]


def test_shards_refuse_a_picture_that_does_not_decode(local, tmp_path):
    """An older dataset, whose ledgers lacked digests, re-hashed over a garbage picture: the
    digests match, the picture still does not decode."""
    from teeter.data.verify import VerifyError

    copy, images = damaged_copy(local, tmp_path)
    (copy / images[2]).write_bytes(b"\x89PNG\r\n\x1a\n" + b"\0" * 64)
    for ledger in (copy / "work").glob("*.jsonl"):
        rows = [json.loads(line) for line in ledger.read_text().splitlines()]
        ledger.write_text(
            "".join(json.dumps({k: v for k, v in r.items() if "sha256" not in k}) + "\n" for r in rows)
        )
    generate(copy, SMALL, workers=1, progress=False)
    with pytest.raises(VerifyError, match=f"{images[2]} does not decode as a picture"):
        write_shards(copy, tmp_path / "s")


def test_shards_into_the_dataset_folder_itself_are_refused(local, tmp_path, capsys):
    copy, _ = damaged_copy(local, tmp_path)
    before = sorted(p.name for p in copy.iterdir())
    assert main(["shards", str(copy), "--out", str(copy) + "/", "--quiet"]) == 2
    assert "is the dataset folder itself" in capsys.readouterr().err
    assert sorted(p.name for p in copy.iterdir()) == before
