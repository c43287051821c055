"""Builds at a storage URL used as a careless, unlucky or hostile user would: a real S3
API (moto on 127.0.0.1) through s3fs. A user's files are never taken as a build's; one
build holds a URL, and a holder that lost its lease writes nothing more; whatever stops
the storage (a bad name, credentials, an endpoint that does not answer, a server lost
mid-build) is one line, credentials masked, exit 3, and ends; a cut shard is rendered
again, never sealed. docs/promises.md says each."""
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

pytest.importorskip("s3fs")
pytest.importorskip("moto")

from artgen.builder import Build, load_recipe  # noqa: E402
from artgen.builder.lease import Lease, LeaseLost, holds  # noqa: E402
from artgen.cli.main import main  # noqa: E402
from artgen.errors import FolderBusy  # noqa: E402
from artgen.shards.verify import verify  # noqa: E402
from artgen.storage import Store  # noqa: E402
from helpers import tiny_recipe  # noqa: E402

def recipe_file(folder: Path, specs=("table",), per_joint=1, per_shard=2) -> Path:
    return tiny_recipe(folder / f"r-{len(specs)}-{per_joint}-{per_shard}.toml", specs,
                       per_joint, name="hostile", seed=5, size=32, per_shard=per_shard,
                       test_share=0.0)


@pytest.fixture(scope="module")
def recipe(tmp_path_factory) -> Path:
    return recipe_file(tmp_path_factory.mktemp("recipe"))


@pytest.fixture(scope="module")
def built(s3, recipe) -> str:
    url = "s3://bkt/hostile/built"
    assert Build(load_recipe(recipe), url).run(progress=False).failures == 0
    return url


def fresh_copy(s3, url: str, name: str) -> str:
    """A test's own copy of the URL build (tests here break it on purpose)."""
    target = f"s3://bkt/hostile/{name}"
    s3.rm(target, recursive=True) if s3.exists(target) else None
    for path in s3.find(url):
        s3.pipe_file(f"{target}/{path.removeprefix(url[len('s3://'):] + '/')}",
                     s3.cat_file(path))
    return target


def build_argv(recipe: Path, out: str, *more: str) -> list[str]:
    return ["build", str(recipe), "--out", out, "--no-progress", *more]


def artgen(*argv: str, env: dict | None = None, **kw) -> subprocess.Popen:
    """artgen in a process of its own (its own session: a signal reaches its workers)."""
    return subprocess.Popen([sys.executable, "-m", "artgen.cli", *argv],
                            env={**os.environ, **(env or {})}, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, start_new_session=True,
                            **kw)


def present(s3, path: str) -> bool:
    """Whether the object is there now (not in the client's listing cache)."""
    s3.invalidate_cache()
    return s3.exists(path)


def wait_for(check, seconds: float, what: str):
    deadline = time.monotonic() + seconds
    while not (found := check()):
        if time.monotonic() > deadline:
            raise AssertionError(f"no {what} within {seconds:g} s")
        time.sleep(0.1)
    return found


# -- a user's files are not a build's ------------------------------------------------------
@pytest.mark.parametrize("name, content", [
    ("manifest.json", b'{"my": "own manifest"}\n'),
    ("failures.jsonl", b'{"key": "mine"}\n{"key": "no newline at the end"}'),
    ("index.jsonl", b'{"key": "unterminated line'),
])
@pytest.mark.parametrize("where", ["folder", "url"])
def test_a_builds_file_names_without_build_json_are_a_users_and_stay_untouched(
        s3, recipe, tmp_path, capsys, where, name, content):
    if where == "folder":
        out = tmp_path / "mine"
        out.mkdir()
        (out / name).write_bytes(content)
        out = str(out)

        def read() -> bytes:
            return (Path(out) / name).read_bytes()
    else:
        out = f"s3://bkt/users/{name}"
        s3.pipe_file(f"{out}/{name}", content)

        def read() -> bytes:
            return s3.cat_file(f"{out}/{name}")
    for extra in ([], ["--allow-nonempty"]):
        assert main(build_argv(recipe, out, *extra)) == 2
        err = capsys.readouterr().err
        assert f"{out} holds no artgen build (build.json is missing) but entries named " \
            f"as a build's own ({name})" in err and err.count("\n") == 1, err
        assert read() == content
    there = os.listdir(out) if where == "folder" else \
        [p.rsplit("/", 1)[-1] for p in s3.ls(out, refresh=True)]
    assert there == [name]                      # nothing written beside it


def test_a_prefix_whose_objects_lie_in_sub_folders_is_not_empty(s3, recipe, capsys):
    url = "s3://bkt/users/nested"
    s3.pipe_file(f"{url}/data/keep.bin", b"\x00keep")
    s3.pipe_file(f"{url}/notes/report.txt", b"my report")
    assert main(build_argv(recipe, url)) == 2
    err = capsys.readouterr().err
    assert f"{url} is not empty and holds no artgen build (data, notes)" in err, err
    assert not present(s3, f"{url}/build.json")
    assert main(build_argv(recipe, url, "--allow-nonempty")) == 0
    assert s3.cat_file(f"{url}/data/keep.bin") == b"\x00keep"
    assert verify(url).ok


def test_artgens_own_write_probe_is_not_a_foreign_object(s3, recipe):
    """A second build started in the same second finds the first one's probe."""
    url = "s3://bkt/users/probed"
    s3.pipe_file(f"{url}/.artgen-probe-0123456789abcdef", b"artgen")
    assert main(build_argv(recipe, url)) == 0


# -- shards that are not whole ---------------------------------------------------------------
def _drop_from_index(s3, url: str, shard: str) -> int:
    lines = s3.cat_file(f"{url}/index.jsonl").decode().splitlines()
    kept = [x for x in lines if json.loads(x)["shard"] != shard]
    s3.pipe_file(f"{url}/index.jsonl", "".join(x + "\n" for x in kept).encode())
    return len(lines) - len(kept)


@pytest.mark.parametrize("damage", ["cut in half", "text"])
def test_a_shard_at_the_url_that_is_not_whole_is_rendered_again_not_resealed(
        s3, built, recipe, damage):
    url = fresh_copy(s3, built, f"cut-{damage.replace(' ', '-')}")
    shard = f"{url}/train-000000.tar"
    whole = s3.cat_file(shard)
    s3.pipe_file(shard, whole[:len(whole) // 2] if damage == "cut in half"
                 else b"not a tar, 19 bytes")
    lost = _drop_from_index(s3, url, "train-000000.tar")     # a lost driver's leavings
    again = Build(load_recipe(recipe), url).run(workers=1, progress=False)
    assert again.rendered_now == lost and again.failures == 0
    assert s3.cat_file(shard) == whole                       # rendered again, bit for bit
    assert verify(url).ok


def test_a_fresh_folder_holding_a_shard_named_text_file_is_refused(recipe, tmp_path,
                                                                   capsys):
    out = tmp_path / "fresh"
    out.mkdir()
    (out / "train-000000.tar").write_text("not a tar, 19 bytes")
    assert main(build_argv(recipe, str(out), "--allow-nonempty")) == 2
    assert "entries named as a build's own (train-000000.tar)" in capsys.readouterr().err
    assert (out / "train-000000.tar").read_text() == "not a tar, 19 bytes"


@pytest.mark.parametrize("where", ["folder", "url"])
def test_stats_of_a_cut_shard_is_one_line_naming_it(s3, built, tmp_path, capsys, where):
    url = fresh_copy(s3, built, "stats-cut")
    if where == "folder":
        target = tmp_path / "b"
        s3.get(url, str(target), recursive=True)
        shard = target / "train-000000.tar"
        shard.write_bytes(shard.read_bytes()[:1500])
        target = str(target)
    else:
        target = url
        s3.pipe_file(f"{url}/train-000000.tar", s3.cat_file(f"{url}/train-000000.tar")[:1500])
    code = main(["shards", "stats", target])
    err = capsys.readouterr().err
    assert code == 2 and "train-000000.tar" in err and "cut short" in err, err
    assert err.count("\n") == 1 and "Traceback" not in err


# -- storage that cannot take a build -------------------------------------------------------
@pytest.mark.parametrize("url, says", [
    ("s3://Bad_Bucket!/x", "s3://Bad_Bucket!/x: not a bucket name or key the store accepts"),
    ("s3://user:secret@bkt/x", "s3://***@bkt/x: credentials in a URL are not read"),
    ("s3://bkt/..", "s3://bkt/..: '.' and '..' are not folder names in a storage URL"),
    ("s3://bkt/a/./b", "s3://bkt/a/./b: '.' and '..' are not folder names"),
])
def test_a_url_the_store_refuses_is_one_line_exit_3_credentials_masked(s3, recipe, capsys,
                                                                     url, says):
    for argv in (build_argv(recipe, url), ["shards", "verify", url]):
        code = main(argv)
        err = capsys.readouterr().err
        assert code == 3 and says in err and err.count("\n") == 1, (argv, err)
        assert "secret" not in err
    assert [p for p in s3.find("bkt") if "/.." in p or "/./" in p] == []


@pytest.mark.parametrize("endpoint", ["http://127.0.0.1:{port}",
                                      "http://user:secret@127.0.0.1:{port}"])
def test_an_endpoint_that_does_not_answer_is_one_line_exit_3(recipe, endpoint):
    import socket
    with socket.socket() as s:              # a port nothing listens on
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    env = {"AWS_ENDPOINT_URL": endpoint.format(port=port)}
    for argv in (build_argv(recipe, "s3://bkt/x"), ["shards", "stats", "s3://bkt/x"]):
        run = artgen(*argv, env=env)
        _, err = run.communicate(timeout=240)
        assert run.returncode == 3, err[-2000:]
        assert err.strip().startswith("artgen: error: s3://bkt/x: the storage cannot be "
                                      "reached") and err.count("\n") == 1, err
        assert "secret" not in err


def test_wrong_credentials_say_not_authorised_to_read_or_write(recipe):
    """A server that checks credentials (moto's IAM, none of whose users is ours)."""
    from helpers import S3Server
    server = S3Server(INITIAL_NO_AUTH_ACTION_COUNT="0")
    try:
        env = {**server.env, "AWS_ACCESS_KEY_ID": "nobody"}
        for argv, verb in ((["shards", "verify", "s3://bkt/x"], "read"),
                           (["shards", "stats", "s3://bkt/x"], "read"),
                           (build_argv(recipe, "s3://bkt/x"), "write")):
            run = artgen(*argv, env=env)
            _, err = run.communicate(timeout=240)
            assert run.returncode == 3 and err.strip() == (
                f"artgen: error: s3://bkt/x: not authorised to {verb} (permission denied: "
                "check the credentials and what they allow)"), err
    finally:
        server.stop()


@pytest.mark.slow
def test_storage_lost_mid_build_stops_it_with_exit_3(tmp_path):
    """The S3 server stopped once the first shard lands: the build ends, exit 3, the
    storage named; not respawned workers and requeued shards forever."""
    from helpers import S3Server
    server = S3Server()
    try:
        fs = server.filesystem()
        fs.mkdir("bkt")
        recipe = recipe_file(tmp_path, ("table", "storage_furniture"), 2, 1)
        run = artgen(*build_argv(recipe, "s3://bkt/lost", "--workers", "2"),
                     env={**server.env, "ARTGEN_LEASE_S": "6",
                          "ARTGEN_CACHE": str(tmp_path / "cache")})
        wait_for(lambda: any(p.endswith(".tar") for p in fs.find("bkt/lost")), 240,
                 "shard at the URL")
        server.stop()
        _, err = run.communicate(timeout=300)
    finally:
        if run.poll() is None:
            os.killpg(run.pid, signal.SIGKILL)
        server.stop()
    assert run.returncode == 3, err[-3000:]
    last = err.strip().splitlines()[-1]
    assert last.startswith("artgen: error: s3://bkt/lost") and ("cannot be reached" in last
                                                                or "lease" in last), last


# -- one holder of a lease ---------------------------------------------------------------------
@pytest.fixture(params=["s3", "memory"])
def store(request, s3) -> str:
    """A URL on a store with conditional writes of its own (S3's ETags) and on one
    without (memory://: the content compared before each write)."""
    return "s3://bkt/leases/one" if request.param == "s3" else "memory://leases/one"


def opened(url: str) -> Store:
    """The store at `url`, its client's first request made (an S3 client sets up its
    session then: on a loaded machine longer than these tests' 1 s leases)."""
    bucket = Store(url)
    bucket.read_bytes(".lock")
    return bucket


def test_a_paused_holder_loses_its_lease_and_never_renews_or_releases_the_takers(store):
    bucket = opened(store)
    paused = Lease(bucket, seconds=1.0)
    paused.acquire()
    with pytest.raises(FolderBusy, match="is being built by process"):
        Lease(bucket, seconds=1.0).acquire()           # renewed: held
    time.sleep(1.3)                                     # paused past its lease
    taker = Lease(bucket, seconds=1.0)
    taker.acquire()
    assert holds(bucket, taker.owner) and not holds(bucket, paused.owner)
    with pytest.raises(LeaseLost, match="lost its lease to process"):
        paused.renew()
    with pytest.raises(LeaseLost):
        paused.check()                                  # it stays lost
    paused.release()                                    # the taker's lease stays
    assert holds(bucket, taker.owner)
    taker.renew()
    taker.release()
    assert bucket.read_bytes(".lock") is None


def test_a_stale_lease_taken_by_two_builds_at_once_goes_to_one(store):
    """Two builds find the same stale lease: the conditional write lets one in."""
    bucket = opened(store)
    stale = Lease(bucket, seconds=1.0)
    stale.acquire()
    time.sleep(1.3)
    first, second = Lease(bucket, seconds=1.0), Lease(bucket, seconds=1.0)
    held = bucket.read_tagged(".lock")
    first.acquire()
    assert bucket.replace(".lock", b"{}", held[1]) is None   # the second's write refused
    with pytest.raises(FolderBusy, match="is being built"):
        second.acquire()
    first.release()


@pytest.mark.slow
def test_a_build_paused_past_its_lease_stops_when_it_resumes_and_the_taker_finishes(
        s3, tmp_path):
    """Build A is stopped (SIGSTOP) longer than its lease; build B takes the URL over;
    A resumes, finds the lease lost and stops with exit 3 writing nothing more; B
    finishes a build `verify` passes, and releases the lease."""
    url = "s3://bkt/leases/paused"
    recipe = recipe_file(tmp_path, ("table", "storage_furniture"), 2, 1)
    env = {"ARTGEN_LEASE_S": "3"}                 # two machines: two working copies
    a = artgen(*build_argv(recipe, url), env={**env, "ARTGEN_CACHE": str(tmp_path / "a")})
    try:
        wait_for(lambda: any(p.endswith(".tar") for p in s3.find(url)), 240, "first shard")
        first = json.loads(s3.cat_file(f"{url}/.lock"))["owner"]
        os.killpg(a.pid, signal.SIGSTOP)
        time.sleep(4)
        b = artgen(*build_argv(recipe, url), env={**env, "ARTGEN_CACHE": str(tmp_path / "b")})
        wait_for(lambda: present(s3, f"{url}/.lock") and json.loads(
            s3.cat_file(f"{url}/.lock"))["owner"] != first, 120, "lease taken over")
        os.killpg(a.pid, signal.SIGCONT)
        _, a_err = a.communicate(timeout=120)
        assert a.returncode == 3 and "lost its lease" in a_err.strip().splitlines()[-1], \
            a_err[-3000:]
        _, b_err = b.communicate(timeout=400)
        assert b.returncode == 0, b_err[-3000:]
    finally:
        for run in (a, locals().get("b")):
            if run is not None and run.poll() is None:
                os.killpg(run.pid, signal.SIGCONT)
                os.killpg(run.pid, signal.SIGKILL)
    assert not present(s3, f"{url}/.lock") and verify(url).ok
    assert json.loads(s3.cat_file(f"{url}/manifest.json"))["complete"]


@pytest.mark.slow
def test_a_build_stopped_by_sigterm_releases_its_lease(s3, tmp_path):
    url = "s3://bkt/leases/term"
    recipe = recipe_file(tmp_path, ("table", "storage_furniture"), 2, 1)
    run = artgen(*build_argv(recipe, url))
    try:
        wait_for(lambda: present(s3, f"{url}/.lock"), 120, "lease")
        time.sleep(1)
        run.send_signal(signal.SIGTERM)                 # as timeout, Slurm, Kubernetes do
        _, err = run.communicate(timeout=120)
    finally:
        if run.poll() is None:
            os.killpg(run.pid, signal.SIGKILL)
    assert run.returncode == 143 and err.strip().splitlines()[-1] == \
        "artgen: stopped by SIGTERM", err[-2000:]
    assert not present(s3, f"{url}/.lock")
    assert main(build_argv(recipe, url)) == 0             # the rerun is not refused


# -- bookkeeping that is not artgen's ---------------------------------------------------------
def test_a_foreign_index_of_valid_json_is_named_at_its_url(s3, built, recipe, capsys):
    url = fresh_copy(s3, built, "foreign-index")
    s3.pipe_file(f"{url}/index.jsonl", b'{"name": "a list of mine", "rows": 3}\n')
    code = main(build_argv(recipe, url))
    err = capsys.readouterr().err
    assert code == 2 and f"{url}/index.jsonl:1: not an artgen IndexEntry record" in err, err
    assert "__init__" not in err and "cache" not in err
