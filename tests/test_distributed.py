"""Sweeps on a Dask cluster (the `[distributed]` extra, installed by .ci/run): a LocalCluster of
2 worker processes gives the serial result to the last bit, resumes from its zarr store, records
a failing row with its parameters, survives a killed worker and a killed driver, and refuses a
dead scheduler and a foreign store before any work."""

import os
import signal
import subprocess
import sys
import textwrap
import time
import warnings

import cloudpickle
import equinox as eqx
import jax.numpy as jnp
import numpy as np
import pytest

import activesolid_jax as asj

cloudpickle.register_pickle_by_value(sys.modules[__name__])  # the workers cannot import this test module

GRID = asj.PeriodicGrid(8)
PARAMS = {"rate": np.array([0.2, 0.35, 0.5]), "gamma_t1": np.array([0.5, 1.0, 2.0, 4.0])}  # 12 rows


def observables(p):
    """Uniform drive with T1s on a small torus (as in test_sweep): a real jitted run."""
    eye = jnp.broadcast_to(jnp.eye(2), GRID.shape + (2, 2))
    model = asj.ActiveSolid(m=jnp.diag(jnp.stack([p["rate"], -p["rate"]])), gamma_t1=p["gamma_t1"], mechanics=False)
    g, a = asj.integrate(GRID, eye, eye, model=model, ts=jnp.array([0.0, 1.0]), rtol=1e-9, atol=1e-11)
    f = asj.derive_fields(GRID, model, 1.0, g[-1], a[-1])
    periods = f.boundary
    return {"aspect_ratio": jnp.abs(periods[0]) / jnp.abs(periods[1]),
            "periods": jnp.stack([jnp.real(periods), jnp.imag(periods)], axis=-1)}


def quick_observables(p):
    """A cheap smooth function of the row with a vector output (the default tests: the cluster
    machinery, not the physics, is what they time)."""
    r, g = p["rate"], p["gamma_t1"]
    x = jnp.linspace(0.0, 1.0, 5)
    v = jnp.exp(-g * x) * jnp.sin(7.0 * r * x + g)
    return {"aspect_ratio": jnp.sum(v ** 2) / (1.0 + r), "periods": jnp.stack([v[:2], v[2:4]])}


def failing_observables(p):
    """`quick_observables`, but the rows with rate > 0.45 raise (an ``equinox.error_if``)."""
    rate = eqx.error_if(p["rate"], p["rate"] > 0.45, "rate above 0.45 is not allowed")
    return quick_observables({"rate": rate, "gamma_t1": p["gamma_t1"]})


@pytest.fixture(scope="module")
def client():
    c = asj.connect("local:2")
    yield c
    cluster = c.cluster
    c.close()
    cluster.close()


@pytest.fixture(scope="module")
def serial():
    return asj.sweep(quick_observables, PARAMS, chunk_size=3)  # the same 3-row program as each cluster task


def test_cluster_sweep_is_the_serial_sweep_to_the_last_bit_and_resumes(client, serial, tmp_path, monkeypatch):
    store = tmp_path / "results" / "sweep.zarr"
    store.parent.mkdir()
    monkeypatch.setenv("ACTIVESOLID_JAX_CACHE", str(tmp_path / "user-cache"))  # the user's cache folder
    ds = asj.sweep(quick_observables, PARAMS, client=client, store=str(store), chunk_size=3, progress=False)
    assert ds.attrs["n_chunks"] == 4 and ds.attrs["chunks_run"] == 4 and ds.attrs["failed_rows"] == 0
    for k in ("aspect_ratio", "periods"):
        assert ds[k].dims == serial[k].dims
        np.testing.assert_array_equal(ds[k].values, serial[k].values)  # bitwise
    np.testing.assert_array_equal(ds["rate"].values, PARAMS["rate"])
    assert not np.any(ds["failed"].values)
    # the workers wrote their compiled programs to the user's cache folder, not the results folder
    assert any(p.is_file() for p in (tmp_path / "user-cache").rglob("*"))
    assert sorted(p.name for p in store.parent.iterdir()) == ["sweep.zarr"]
    import xarray as xr

    with warnings.catch_warnings():
        warnings.simplefilter("error")  # consolidated metadata: no warning from a plain open
        assert xr.open_zarr(store)["aspect_ratio"].size == serial["aspect_ratio"].size  # one row per sample
    again = asj.sweep(quick_observables, PARAMS, client=client, store=str(store), chunk_size=3, progress=False)
    assert again.attrs["chunks_run"] == 0  # everything was done: nothing runs
    np.testing.assert_array_equal(again["aspect_ratio"].values, serial["aspect_ratio"].values)
    # the store a task leaves when it dies inside its zarr write: chunk 1 (rows 3-5) half written
    # (row 3 lost) and not marked. The rerun redoes that chunk alone and writes the same rows.
    import xarray as xr

    xr.Dataset({"aspect_ratio": (("sample",), np.full(1, np.nan))}).to_zarr(
        store, region={"sample": slice(3, 4)}, consolidated=False)
    xr.Dataset({"chunk_done": (("chunk",), np.zeros(1, np.int8))}).to_zarr(
        store, region={"chunk": slice(1, 2)}, consolidated=False)
    redo = asj.sweep(quick_observables, PARAMS, client=client, store=str(store), chunk_size=3, progress=False)
    assert redo.attrs["chunks_run"] == 1
    for k in ("aspect_ratio", "periods"):
        np.testing.assert_array_equal(redo[k].values, serial[k].values)
    # another sweep on this store is refused, before any work
    other = {"rate": PARAMS["rate"], "gamma_t1": PARAMS["gamma_t1"] * 2}
    with pytest.raises(ValueError, match="holds a different sweep"):
        asj.sweep(quick_observables, other, client=client, store=str(store), chunk_size=3, progress=False)
    with pytest.raises(ValueError, match="holds a different sweep"):
        asj.sweep(quick_observables, PARAMS, client=client, store=str(store), chunk_size=4, progress=False)
    with pytest.raises(ValueError, match="holds a different sweep"):
        asj.sweep(quick_observables, PARAMS, client=client, store=str(store), chunk_size=3, key="config b",
                  progress=False)


def test_a_failing_row_is_recorded_with_its_parameters_and_the_others_go_on(client, serial, tmp_path):
    with pytest.warns(UserWarning, match=r"row \d+ \{'rate': 0.5, 'gamma_t1': .*\} failed: .*rate above 0.45"):
        ds = asj.sweep(failing_observables, PARAMS, client=client, store=str(tmp_path / "f.zarr"), chunk_size=3,
                       progress=False)
    failed = ds["failed"].values.astype(bool)
    assert failed.shape == (3, 4) and np.all(failed[2]) and not np.any(failed[:2])  # rate 0.5: the third row
    assert ds.attrs["failed_rows"] == 4
    assert all("rate above 0.45" in str(e) for e in ds["error"].values[2])
    assert np.all(np.isnan(ds["aspect_ratio"].values[2]))
    np.testing.assert_allclose(ds["aspect_ratio"].values[:2], serial["aspect_ratio"].values[:2], rtol=1e-12, atol=0)


def test_foreign_and_unwritable_stores_and_a_dead_scheduler_are_refused_before_any_work(client, tmp_path):
    import xarray as xr

    xr.Dataset({"x": ("i", np.zeros(3))}).to_zarr(tmp_path / "foreign.zarr", consolidated=False)
    with pytest.raises(ValueError, match="was not written by activesolid_jax.sweep"):
        asj.sweep(quick_observables, PARAMS, client=client, store=str(tmp_path / "foreign.zarr"), progress=False)
    (tmp_path / "file.zarr").write_text("not a store")
    with pytest.raises(ValueError, match="is not a sweep store"):
        asj.sweep(quick_observables, PARAMS, client=client, store=str(tmp_path / "file.zarr"), progress=False)
    with pytest.raises(ValueError, match="does not exist"):
        asj.sweep(quick_observables, PARAMS, client=client, store=str(tmp_path / "missing" / "s.zarr"), progress=False)
    with pytest.raises(ValueError, match="`client` needs `store`"):
        asj.sweep(quick_observables, PARAMS, client=client)
    with pytest.raises(ValueError, match="`store` applies to a sweep on a Dask cluster"):
        asj.sweep(quick_observables, PARAMS, store=str(tmp_path / "s.zarr"))
    t = time.perf_counter()
    with pytest.raises(ConnectionError, match="no Dask scheduler answered at 'tcp://127.0.0.1:9'"):
        asj.connect("tcp://127.0.0.1:9", timeout=3)
    assert time.perf_counter() - t < 10
    with pytest.raises(ValueError, match="'local:N' needs an integer N"):
        asj.connect("local:two")


def test_a_driver_stopped_while_it_creates_the_store_leaves_no_half_written_store(client, tmp_path, monkeypatch):
    """The store is built beside its path and renamed into place: a reader (the CI's poll of a
    running sweep once read a store whose array metadata were not all written) or a rerun sees
    no store or a whole one."""
    from activesolid_jax._distributed import distributed as dist

    def stopped(*a, **k):
        raise KeyboardInterrupt

    store = tmp_path / "s.zarr"
    with monkeypatch.context() as m:
        m.setattr(dist.os, "rename", stopped)
        with pytest.raises(KeyboardInterrupt):
            asj.sweep(quick_observables, PARAMS, client=client, store=str(store), chunk_size=3, progress=False)
    assert list(tmp_path.iterdir()) == []  # neither the store nor its building folder
    ds = asj.sweep(quick_observables, PARAMS, client=client, store=str(store), chunk_size=3, progress=False)
    assert ds.attrs["chunks_run"] == 4 and sorted(p.name for p in tmp_path.iterdir()) == ["s.zarr"]


def test_scheduler_addresses_are_parsed_strictly_within_a_second():
    """`localhost:PORT` is an address (it once read as `local:N`, which would start PORT
    workers); a spec that is neither 'local:N' nor an address is a one-line error naming
    `scheduler`, before anything starts."""
    from activesolid_jax._distributed.distributed import parse_scheduler

    t = time.perf_counter()
    assert parse_scheduler("local") == ("local", 2)
    assert parse_scheduler("local:3") == ("local", 3)
    assert parse_scheduler("localhost:8786") == ("address", "tcp://localhost:8786")
    assert parse_scheduler("10.0.0.7:8786") == ("address", "tcp://10.0.0.7:8786")
    assert parse_scheduler("tcp://scheduler:8786") == ("address", "tcp://scheduler:8786")
    assert parse_scheduler("tls://[::1]:8786") == ("address", "tls://[::1]:8786")
    for bad, match in (("local:two", "needs an integer N"), ("local:0", "at least 1"), ("localhost", "host:port"),
                       ("http://x:1", "unknown protocol 'http'"), ("host:99999", "port in 1-65535"),
                       ("", "must be 'local'"), (8786, "must be 'local'")):
        with pytest.raises(ValueError, match="`scheduler`") as err:
            parse_scheduler(bad)
        assert match in str(err.value) and "\n" not in str(err.value)
    with pytest.raises(ConnectionError, match="no Dask scheduler answered at 'tcp://localhost:9'"):
        asj.connect("localhost:9", timeout=0.5)
    assert time.perf_counter() - t < 5


def test_sweep_tables_are_checked_before_any_worker_starts(tmp_path, capsys):
    """A NaN in the CLI's sweep table, and a wrong-typed value through the API, are one-line
    errors naming the parameter, within a second and before a worker starts (the serial and
    the cluster paths share the check)."""
    from activesolid_jax.cli import main

    with pytest.raises(TypeError, match=r"`params\['rate'\]` must be a 1-D array of numbers"):
        asj.sweep(quick_observables, {"rate": ["fast", "slow"], "gamma_t1": [1.0]})
    with pytest.raises(ValueError, match=r"`params\['rate'\]` contains NaN"):
        asj.sweep(quick_observables, {"rate": [0.1, float("nan")], "gamma_t1": [1.0]})
    cfg = tmp_path / "sweep.toml"
    cfg.write_text("[grid]\nkind = 'torus'\nn = 8\n[sweep]\nrate = [0.2, nan]\ngamma_t1 = [1.0]\n")
    for extra in ([], ["--scheduler", "local:2"]):
        t = time.perf_counter()
        assert main(["sweep", str(cfg), "--out", str(tmp_path / "out"), *extra]) == 2
        err = capsys.readouterr().err.strip()
        assert "`sweep.rate`" in err and "finite" in err and len(err.splitlines()) == 1, err
        assert time.perf_counter() - t < 1.0
        assert not (tmp_path / "out").exists()


@pytest.mark.slow  # ~1 min: a worker is killed mid-sweep and restarted by its nanny
def test_a_killed_worker_loses_and_duplicates_no_row(tmp_path):
    c = asj.connect("local:2")
    try:
        pids = list(c.run(os.getpid).values())
        killed = []

        def kill_one(chunk, done, total):
            if not killed:  # after the first finished chunk: the other worker is mid-task
                os.kill(pids[0], signal.SIGKILL)
                killed.append(pids[0])

        from activesolid_jax._distributed.distributed import SweepOptions, distributed_sweep
        from activesolid_jax._distributed.sweep import parameter_table

        seen = []
        ds = distributed_sweep(observables, PARAMS, client=c, store=str(tmp_path / "k.zarr"),
                               local=(asj.sweep, parameter_table), options=SweepOptions(chunk_size=2, progress=False),
                               on_chunk=lambda ch, d, t: (seen.append(ch), kill_one(ch, d, t)))
    finally:
        cluster = c.cluster
        c.close()
        cluster.close()
    assert killed and sorted(seen) == list(range(6))  # every chunk reported finished exactly once
    import xarray as xr

    assert np.all(xr.open_zarr(tmp_path / "k.zarr", consolidated=False)["chunk_done"].values == 1)
    # 2-row tasks: compare with the 2-row serial program (the same program, bit for bit)
    ref = asj.sweep(observables, PARAMS, chunk_size=2)
    np.testing.assert_array_equal(ds["aspect_ratio"].values, ref["aspect_ratio"].values)
    np.testing.assert_array_equal(ds["periods"].values, ref["periods"].values)


def _die_before_the_first_mark(flag):
    """On a worker: the first task (on any worker) to finish writing its rows kills its own
    process before it marks the chunk done (`flag` records that one did)."""
    import activesolid_jax._distributed.distributed as dist

    mark = dist._mark_done

    def dying(store, c):
        try:
            fd = os.open(flag, os.O_CREAT | os.O_EXCL | os.O_WRONLY)
        except FileExistsError:
            return mark(store, c)
        os.write(fd, str(c).encode())
        os.close(fd)
        os.kill(os.getpid(), signal.SIGKILL)

    dist._mark_done = dying


@pytest.mark.slow  # ~30 s: a worker dies between its region write and its chunk mark
def test_a_worker_killed_between_its_rows_and_its_mark_leaves_every_row_once(tmp_path, serial):
    flag = tmp_path / "killed"
    c = asj.connect("local:2")
    try:
        c.run(_die_before_the_first_mark, str(flag))
        from activesolid_jax._distributed.distributed import SweepOptions, distributed_sweep
        from activesolid_jax._distributed.sweep import parameter_table

        seen = []
        ds = distributed_sweep(quick_observables, PARAMS, client=c, store=str(tmp_path / "m.zarr"),
                               local=(asj.sweep, parameter_table), options=SweepOptions(chunk_size=3, progress=False),
                               on_chunk=lambda ch, d, t: seen.append(ch))
    finally:
        cluster = c.cluster
        c.close()
        cluster.close()
    killed_chunk = int(flag.read_text())  # a worker did die after writing this chunk's rows
    assert 0 <= killed_chunk < 4 and sorted(seen) == [0, 1, 2, 3]  # the scheduler redid it: each reported once
    import xarray as xr

    assert np.all(xr.open_zarr(tmp_path / "m.zarr", consolidated=False)["chunk_done"].values == 1)
    for k in ("aspect_ratio", "periods"):
        np.testing.assert_array_equal(ds[k].values, serial[k].values)


@pytest.mark.slow  # ~1-2 min: a driver subprocess is killed mid-sweep, then the command is rerun
def test_a_killed_driver_and_a_rerun_run_only_the_unfinished_chunks(tmp_path):
    import xarray as xr

    store = tmp_path / "d.zarr"
    script = textwrap.dedent(f"""
        import sys, time
        sys.path.insert(0, {os.path.dirname(__file__)!r})
        import jax; jax.config.update("jax_enable_x64", True)
        import cloudpickle, test_distributed as td
        cloudpickle.register_pickle_by_value(td)
        import activesolid_jax as asj
        c = asj.connect("local:1")
        asj.sweep(td.slow_observables, td.PARAMS, client=c, store={str(store)!r}, chunk_size=1, progress=False)
    """)
    proc = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                            start_new_session=True)
    done_before = 0
    try:
        deadline = time.time() + 240
        while time.time() < deadline and proc.poll() is None:
            time.sleep(0.5)
            if (store / "chunk_done").exists():
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore")
                    done_before = int(xr.open_zarr(store, consolidated=False)["chunk_done"].values.sum())
                if done_before >= 3:
                    break
    finally:
        os.killpg(proc.pid, signal.SIGKILL)  # the driver and its local cluster
        proc.wait()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        done_before = int(xr.open_zarr(store, consolidated=False)["chunk_done"].values.sum())
    assert 3 <= done_before < 12, done_before
    c = asj.connect("local:2")
    try:
        ds = asj.sweep(slow_observables, PARAMS, client=c, store=str(store), chunk_size=1, progress=False)
    finally:
        cluster = c.cluster
        c.close()
        cluster.close()
    assert ds.attrs["chunks_run"] == 12 - done_before  # only the unfinished chunks ran
    ref = asj.sweep(slow_observables, PARAMS, chunk_size=1)  # the same 1-row program
    np.testing.assert_array_equal(ds["aspect_ratio"].values, ref["aspect_ratio"].values)


def slow_observables(p):
    """`observables` and a 0.5 s pause per call (a host callback), so that a driver can be
    killed mid-sweep."""
    import jax

    def pause(x):
        time.sleep(0.5)
        return x

    rate = jax.pure_callback(pause, jax.ShapeDtypeStruct((), p["rate"].dtype), p["rate"], vmap_method="sequential")
    return observables({"rate": rate, "gamma_t1": p["gamma_t1"]})


def test_the_plain_install_works_without_the_extra():
    """Without dask, zarr (hidden here): the package imports and sweeps; `connect` names the extra."""
    code = textwrap.dedent("""
        import sys
        for m in ("dask", "distributed", "zarr"):
            sys.modules[m] = None
        import activesolid_jax as asj
        try:
            asj.connect("local:2")
        except ImportError as e:
            assert "activesolid_jax[distributed]" in str(e), e
            print("ok")
    """)
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.stdout.strip() == "ok", out.stderr[-2000:]


@pytest.mark.slow  # ~2 min: the shipped sweep config on a 2-worker cluster, then the same command again
def test_the_sweep_command_on_a_local_cluster_resumes_from_its_store(tmp_path):
    import json

    from activesolid_jax.cli import main

    out = tmp_path / "sw"
    assert main(["sweep", "sweep_t1_phase", "--quick", "--out", str(out), "--scheduler", "local:2"]) == 0
    first = json.loads((out / "summary.json").read_text())
    assert first["failed_rows"] == 0 and (out / "sweep.zarr").is_dir() and (out / "sweep.nc").is_file()
    assert main(["sweep", "sweep_t1_phase", "--quick", "--out", str(out), "--scheduler", "local:2", "--resume"]) == 0
    again = json.loads((out / "summary.json").read_text())
    assert again["aspect_ratio"] == first["aspect_ratio"]  # read back from the store, nothing recomputed
    t = time.perf_counter()
    assert main(["sweep", "sweep_t1_phase", "--quick", "--out", str(tmp_path / "dead"), "--scheduler",
                 "tcp://127.0.0.1:9"]) == 2  # a scheduler that does not answer: a one-line error
    assert time.perf_counter() - t < 30 and not (tmp_path / "dead" / "sweep.zarr").exists()


_SBATCH = """#!/bin/bash
# a stand-in for SLURM's sbatch: run the job script on this machine, in its own session
id=$RANDOM$RANDOM
cp "${@: -1}" "$JOBS/job-$id.sh"
"$JOB_PYTHON" - "$JOBS/job-$id.sh" "$JOBS/job-$id.log" > "$JOBS/job-$id.pid" <<'PY'
import subprocess, sys
log = open(sys.argv[2], "w")
p = subprocess.Popen(["bash", sys.argv[1]], stdout=log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                     start_new_session=True)
print(p.pid)
PY
echo "Submitted batch job $id"
"""
_SCANCEL = """#!/bin/bash
for id in "$@"; do [ -f "$JOBS/job-$id.pid" ] && kill -TERM -- -"$(cat "$JOBS/job-$id.pid")" 2>/dev/null; done
exit 0
"""


@pytest.mark.slow  # ~30 s: the docs' dask-jobqueue example against a stand-in sbatch that runs jobs locally
def test_the_slurm_example_runs_through_dask_jobqueue(tmp_path, monkeypatch, serial):
    """docs/distributed.md's SLURM example as written (``SLURMCluster``, ``scale(jobs=...)``), with
    ``sbatch``/``scancel`` replaced by scripts that start each generated job script here: the
    job scripts dask-jobqueue writes start workers that join, and the sweep is the serial one."""
    from dask_jobqueue import SLURMCluster
    from distributed import Client

    bin_ = tmp_path / "bin"
    bin_.mkdir()
    for name, text in (("sbatch", _SBATCH), ("scancel", _SCANCEL), ("squeue", "#!/bin/bash\nexit 0\n")):
        (bin_ / name).write_text(text)
        (bin_ / name).chmod(0o755)
    monkeypatch.setenv("PATH", f"{bin_}{os.pathsep}{os.environ['PATH']}")
    monkeypatch.setenv("JOBS", str(tmp_path))
    monkeypatch.setenv("JOB_PYTHON", sys.executable)
    cluster = SLURMCluster(cores=1, processes=1, memory="2GB", walltime="00:10:00",
                           job_extra_directives=["--gres=gpu:1"], python=sys.executable)
    try:
        script = cluster.job_script()
        assert "#SBATCH --gres=gpu:1" in script and "#SBATCH -t 00:10:00" in script
        cluster.scale(jobs=2)
        client = Client(cluster)
        client.wait_for_workers(2, timeout=120)
        ds = asj.sweep(quick_observables, PARAMS, client=client, store=str(tmp_path / "phase.zarr"), chunk_size=3,
                       compilation_cache=str(tmp_path / "jax_cache"), progress=False)
        client.close()
    finally:
        cluster.close()
    assert len(list(tmp_path.glob("job-*.sh"))) == 2 and ds.attrs["n_workers"] == 2 and ds.attrs["chunks_run"] == 4
    for k in ("aspect_ratio", "periods"):
        np.testing.assert_array_equal(ds[k].values, serial[k].values)


def test_batch_inference_refuses_bad_dataset_lists_by_name(tmp_path, capsys):
    from activesolid_jax.cli import main

    assert main(["infer", "infer_disk_tracks", "--datasets", str(tmp_path / "none*.csv"), "--out",
                 str(tmp_path / "o")]) == 2
    assert "names no file" in capsys.readouterr().err
    assert main(["infer", "infer_disk_tracks", "--datasets", str(tmp_path / "missing.csv"), "--out",
                 str(tmp_path / "o")]) == 2
    assert "no such file" in capsys.readouterr().err
    assert main(["infer", "infer_disk_tracks", "--scheduler", "local:2", "--out", str(tmp_path / "o")]) == 2
    assert "--scheduler applies to --datasets" in capsys.readouterr().err


@pytest.mark.slow  # ~2-3 min: two quick fits of the shipped example on a 2-worker cluster, and a rerun
def test_batch_inference_on_a_cluster_indexes_every_dataset_and_resumes(tmp_path):
    import csv
    import json
    import shutil

    from activesolid_jax._results.config import example_dir
    from activesolid_jax.cli import main

    src = os.path.join(example_dir(), "tracks_disk_example.csv")
    for name in ("embryo_a", "embryo_b"):
        shutil.copy(src, tmp_path / f"{name}.csv")
    (tmp_path / "embryo_c.csv").write_text("not,a,track,file\n1,2\n")  # a damaged export
    out = tmp_path / "fits"
    args = ["infer", "infer_disk_tracks", "--quick", "--datasets", str(tmp_path / "embryo_*.csv"), "--out", str(out),
            "--scheduler", "local:2"]
    assert main(args) == 1  # one dataset failed; the others were fitted
    rows = {os.path.basename(r["dataset"]): r for r in csv.DictReader(open(out / "index.csv"))}
    assert [rows[k]["status"] for k in sorted(rows)] == ["ok", "ok", "failed"]
    assert "missing columns" in rows["embryo_c.csv"]["error"]
    for k in ("embryo_a", "embryo_b"):
        s = json.loads((out / k / "summary.json").read_text())
        assert float(rows[k + ".csv"]["noise"]) == pytest.approx(s["noise_um"], rel=1e-12)
        assert float(rows[k + ".csv"]["error_estimate"]) > 0 and int(rows[k + ".csv"]["iterations"]) >= 1
        assert (out / k / "inference.nc").is_file()
    stamp = (out / "embryo_a" / "summary.json").stat().st_mtime
    assert main(args) == 1  # the rerun fits only the unfinished one (and it fails again)
    assert (out / "embryo_a" / "summary.json").stat().st_mtime == stamp
