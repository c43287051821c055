import os
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]

# The tests' Hugging Face `datasets` reads go to a cache of their own, not the user's.
if "HF_DATASETS_CACHE" not in os.environ:
    import tempfile
    os.environ["HF_DATASETS_CACHE"] = tempfile.mkdtemp(prefix="artgen-tests-hf-")
SHARED = REPO.parent / "shared" / "partnet_mobility"


@pytest.fixture(scope="session")
def partnet_root() -> Path:
    if not (SHARED / "7128" / "mobility.urdf").is_file():
        pytest.skip(f"real PartNet-Mobility fixtures not found at {SHARED}")
    return SHARED


@pytest.fixture(scope="session")
def remote_folder() -> Path:
    """The real remote with 57 buttons (../shared/partnet_mobility_many_parts/100809)."""
    folder = SHARED.parent / "partnet_mobility_many_parts" / "100809"
    if not (folder / "mobility.urdf").is_file():
        pytest.skip(f"the many-parts remote not found at {folder}")
    return folder


@pytest.fixture(scope="session")
def procedural_dir(tmp_path_factory) -> Path:
    """Every built-in spec generated once with seed 0."""
    from artgen.assets import builtin_specs, generate
    out = tmp_path_factory.mktemp("procedural")
    for spec in builtin_specs():
        generate(spec, 0, out)
    return out


@pytest.fixture(scope="session")
def box_variant():
    from helpers import box_object

    from artgen.augment import AugmentConfig, make_variant
    return make_variant(box_object(), "hinge", 0, 0, AugmentConfig(augment=False))


@pytest.fixture(scope="session")
def pyrender_renderer():
    from artgen.render.pyrender_backend import PyrenderRenderer
    renderer = PyrenderRenderer()
    yield renderer
    renderer.close()


def pytest_collection_modifyitems(config, items):
    """Files with the most slow tests run first (each file's tests in their order):
    `make test` hands whole files to its workers, and a long file started last keeps
    one core busy after the others are done."""
    from collections import Counter
    slow = Counter(item.path for item in items if item.get_closest_marker("slow"))
    first_seen = {path: k for k, path in enumerate(dict.fromkeys(i.path for i in items))}
    items.sort(key=lambda item: (-slow[item.path], first_seen[item.path]))


MODULE_SERVERS: list = []                 # the `s3` fixture's servers, while their module runs


@pytest.fixture(autouse=True)
def module_servers_alive():
    """A module's S3 server that died between its tests fails the next test with the
    server's own last words, not a connection refused that hides why."""
    for server in MODULE_SERVERS:
        server.check()
    yield


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_makereport(item, call):
    """A test (or a fixture of it) that fails while a module's S3 server is up says, in
    its report, whether that server is still alive and taking connections."""
    report = (yield).get_result()
    if report.failed:
        for server in MODULE_SERVERS:
            try:
                server.check()
                said = f"moto on port {server.port} alive and taking connections"
            except RuntimeError as dead:
                said = str(dead)
            report.sections.append(("S3 server", said))


@pytest.fixture(scope="module")
def s3(tmp_path_factory):
    """An S3 endpoint on 127.0.0.1 for one test module, its bucket `bkt` made, the
    clients' environment (and a cache of artgen's own) set while the module runs; an
    s3fs filesystem of it."""
    pytest.importorskip("s3fs")
    pytest.importorskip("moto")
    from helpers import S3Server
    server = S3Server()
    MODULE_SERVERS.append(server)
    env = {**server.env, "ARTGEN_CACHE": str(tmp_path_factory.mktemp("cache"))}
    saved = {k: os.environ.get(k) for k in env}
    os.environ.update(env)
    try:
        fs = server.filesystem()
        fs.mkdir("bkt")
        yield fs
    finally:
        MODULE_SERVERS.remove(server)
        server.stop()
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v
