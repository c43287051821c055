"""Test helpers: a hand-built object whose surfaces are known analytically."""


def box_object():
    """A unit cube body (centred at the origin) with a lid hinged on its top back edge.

    Built by hand so tests know every surface analytically: the front face is the
    plane x = -0.5 of the body, the lid turns about the line x = 0.5, z = 0.5 along +Y.
    """
    import numpy as np
    import trimesh

    from artgen.assets.articulated import ArticulatedObject, Joint, Link, MeshPart
    body = trimesh.creation.box((1.0, 1.0, 1.0))
    lid = trimesh.creation.box((1.0, 1.0, 0.05),
                               trimesh.transformations.translation_matrix([0, 0, 0.525]))
    links = {"base": Link("base", "body", [MeshPart("body", body)]),
             "lid": Link("lid", "lid", [MeshPart("lid", lid)])}
    joint = Joint("hinge", "revolute", "base", "lid", np.array([0.0, -1.0, 0.0]),
                  np.array([0.5, 0.0, 0.5]), 0.0, 1.2)
    return ArticulatedObject("box", links, {"hinge": joint}, category="Box")


def front_face_depth(variant, camera):
    """(mask, depth): the pixels whose centre ray meets the body's front face (x = const)
    of `box_object` well inside its edges, and the analytic planar depth there."""
    import numpy as np
    body = variant.object.links["base"].parts[0].mesh.vertices
    x0, (ylo, zlo), (yhi, zhi) = body[:, 0].min(), body[:, 1:].min(0), body[:, 1:].max(0)
    o = camera.c2w[:3, 3]
    v, u = np.mgrid[0:camera.height, 0:camera.width] + 0.5
    d = np.stack([(u - camera.cx) / camera.fx, (v - camera.cy) / camera.fy,
                  np.ones_like(u)], -1) @ camera.c2w[:3, :3].T
    t = (x0 - o[0]) / d[..., 0]
    hit = o + t[..., None] * d
    margin = 0.02
    mask = ((hit[..., 1] > ylo + margin) & (hit[..., 1] < yhi - margin) &
            (hit[..., 2] > zlo + margin) & (hit[..., 2] < zhi - margin) & (t > 0))
    return mask, (hit @ camera.w2c[:3, :3].T + camera.w2c[:3, 3])[..., 2]


#: An oblique camera with an off-centre principal point that sees the box's front face.
OBLIQUE = dict(eye=[-1.6, -0.7, 0.5], target=[0.02, 0.05, -0.03], f=150.0, cx=70.3,
               cy=61.9, size=128)


def oblique_camera():
    from artgen.cameras import Camera, look_at
    c = OBLIQUE
    return Camera(look_at(c["eye"], c["target"]), c["f"], c["f"], c["cx"], c["cy"],
                  c["size"], c["size"])


def lpips_files(tmp_path):
    """Random LPIPS weight files in the layouts of torchvision's vgg16 and lpips'."""
    import torch

    from artgen.larm.perceptual import VGG16, vgg_features
    from artgen.recon.lpips import CHANNELS
    g = torch.Generator().manual_seed(5)
    features = vgg_features(VGG16, 30)
    state = {f"features.{k}": v.normal_(0, 0.05, generator=g) if v.ndim > 1 else v
             for k, v in features.state_dict().items()}
    torch.save(state, tmp_path / "vgg16.pth")
    torch.save({f"lin{k}.model.1.weight": torch.rand(1, c, 1, 1, generator=g)
                for k, c in enumerate(CHANNELS)}, tmp_path / "lin.pth")
    return state, tmp_path / "vgg16.pth", tmp_path / "lin.pth"


def recon_objects(partnet_root, folder):
    """The reconstruction tests' objects: two real ones and every built-in spec's."""
    from artgen.assets import builtin_specs, generate, load_object
    objs = {pid: load_object(partnet_root / pid) for pid in ("7128", "40147")}
    for spec in builtin_specs():
        objs[spec.name] = load_object(generate(spec, 0, folder))
    return objs


def variant(objects, name, joint):
    """Variant 0 of `joint` of a reconstruction test object."""
    from artgen.recon.evaluate import variants_of
    return variants_of(objects[name], [joint])[0]


# The oracle's accuracy cases (tests/test_recon_oracle.py): a real door (axis -y, lower
# "-0.0") and a real button that travels 0.008, a procedural door, the oven's two knobs
# (too small to be found without part-aimed views) and a drawer: the accuracy bar on a
# few joints of each kind. benchmarks/joints.py prints the same figures for every
# limited joint of the shared and built-in objects.
ORACLE_CASES = [("7128", "joint_0"), ("7128", "joint_1"), ("microwave", "joint_0"),
                ("oven", "joint_1"), ("oven", "joint_2"), ("table", "joint_0")]


class S3Server:
    """A real S3 API (moto in server mode) on 127.0.0.1, started and stopped by a test:
    `env` is what a client (or an artgen subprocess) needs to reach it; `stop()` takes
    the storage away in the middle of whatever uses it. The server picks its own port
    and says it (a port picked here and handed over could be taken by another test's
    server in between, which this one would then be mistaken for)."""

    def __init__(self, **server_env: str):
        import os
        import re
        import subprocess
        import sys
        import tempfile
        import time
        from pathlib import Path
        self.log = tempfile.NamedTemporaryFile(prefix="moto-", suffix=".log")
        self.process = subprocess.Popen(         # its own session: a signal to the test
            [sys.executable, "-m", "moto.server", "-H", "127.0.0.1", "-p", "0"],
            stdout=self.log, stderr=subprocess.STDOUT, env={**os.environ, **server_env},
            start_new_session=True)               # run's process group does not reach it
        deadline = time.monotonic() + 30
        while not (said := re.search(rb"Running on http://127\.0\.0\.1:(\d+)",
                                     Path(self.log.name).read_bytes())):
            if time.monotonic() > deadline or self.process.poll() is not None:
                self.stop()
                raise RuntimeError("moto did not start: "
                                   + Path(self.log.name).read_text(errors="replace"))
            time.sleep(0.2)
        self.port = int(said[1])
        try:
            self.check()                  # said its port: it must take a connection on it
        except RuntimeError:
            self.stop()
            raise
        self.env = {"AWS_ENDPOINT_URL": f"http://127.0.0.1:{self.port}",
                    "AWS_ACCESS_KEY_ID": "test", "AWS_SECRET_ACCESS_KEY": "test",
                    "AWS_DEFAULT_REGION": "us-east-1", "AWS_EC2_METADATA_DISABLED": "true"}

    def filesystem(self):
        """An s3fs client of this server (the environment must be `env`)."""
        import s3fs
        return s3fs.S3FileSystem(skip_instance_cache=True, endpoint_url=self.env[
            "AWS_ENDPOINT_URL"], key="test", secret="test")

    def check(self) -> None:
        """Raise, with the log's tail, if the server has exited or takes no connection."""
        import socket
        from pathlib import Path
        if self.log.closed:
            return
        state = None if self.process.poll() is None else f"had exited ({self.process.returncode})"
        if state is None and hasattr(self, "port"):
            try:
                socket.create_connection(("127.0.0.1", self.port), timeout=5).close()
            except OSError as e:
                state = f"runs but takes no connection ({e})"
        if state:
            tail = Path(self.log.name).read_text(errors="replace")[-2000:]
            raise RuntimeError(f"moto on port {getattr(self, 'port', '?')} {state}: {tail}")

    def stop(self) -> None:
        """Stop the server (again: nothing); one that had died already says so, with its
        log's tail (a server lost in the middle of a module fails every test after it)."""
        import sys
        if self.log.closed:                       # stopped already (a test took it away)
            return
        try:
            self.check()
        except RuntimeError as died:
            print(died, file=sys.stderr)
        self.process.terminate()
        self.process.wait(10)
        self.log.close()


def tiny_recipe(path, specs=("table",), per_joint=1, *, name="tiny", seed=1, views=2,
                size=40, per_shard=2, test_share=None, extra=""):
    """Write a small procedural recipe (`specs` of asset_specs/objects) to `path`."""
    import json
    split = "" if test_share is None else f"[split]\ntest_share = {test_share}\n"
    path.write_text(f'name = "{name}"\nseed = {seed}\n[objects]\nsource = "procedural"\n'
                    f"specs = {json.dumps(list(specs))}\n[variants]\n"
                    f"per_joint = {per_joint}\n[plan]\nviews = {views}\n[plan.camera]\n"
                    f"width = {size}\nheight = {size}\n[shards]\n"
                    f"samples_per_shard = {per_shard}\n{split}{extra}")
    return path


def matconvnet_file(path, features) -> None:
    """Write the convolutions of a VGG-19 `features` stack as MatConvNet's
    ``imagenet-vgg-verydeep-19.mat`` stores them: ``layers``, a cell per layer, each
    conv a struct (name, type, weights {W (H, W, in, out), b (out, 1)}, size, pad,
    stride) at the index its module has in `features`."""
    import numpy as np
    import scipy.io
    from torch import nn
    layers = np.empty((1, len(features)), dtype=object)
    for i, module in enumerate(features):
        if isinstance(module, nn.Conv2d):
            weights = np.empty((1, 2), dtype=object)
            weights[0, 0] = module.weight.detach().permute(2, 3, 1, 0).numpy()
            weights[0, 1] = module.bias.detach().numpy().reshape(-1, 1)
            layers[0, i] = {"name": f"conv{i}", "type": "conv", "weights": weights,
                            "size": np.array(weights[0, 0].shape), "pad": 1, "stride": 1}
        else:
            layers[0, i] = {"name": f"layer{i}", "type": type(module).__name__.lower()}
    scipy.io.savemat(str(path), {"layers": layers})


def free_port() -> int:
    """A port on 127.0.0.1 free a moment ago (a viewer refuses one taken since)."""
    import socket
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def tiny_checkpoint(path, size: int = 64):
    """An untrained LARM checkpoint at `path` (width 32, one layer, `size` px, seed 0):
    the plumbing of whatever takes a checkpoint, in a second."""
    import torch

    from artgen.larm import checkpoint
    from artgen.larm.config import ModelConfig, parse_config
    from artgen.larm.model import LARM
    config = parse_config({"model": {"width": 32, "layers": 1, "heads": 4},
                           "data": {"size": size}})
    torch.manual_seed(0)
    checkpoint.save(path, {"model": LARM(ModelConfig(width=32, layers=1, heads=4)).state_dict(),
                           "config": config.record(), "step": 0})
    return path
