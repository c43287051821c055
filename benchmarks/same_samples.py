"""Whether a refactor keeps every sample bit for bit: one tiny recipe built by the
artgen of a checkout into a folder (2 workers) and at an S3 URL (moto on 127.0.0.1),
and the SHA-256 over the (key, sample sha256) pairs of each index.

    git worktree add /tmp/before COMMIT
    .venv/bin/python benchmarks/same_samples.py /tmp/before /tmp/out-before
    .venv/bin/python benchmarks/same_samples.py . /tmp/out-after      # the same lines
"""
from __future__ import annotations

import hashlib
import json
import os
import sys
from pathlib import Path


def main() -> int:
    repo, out = Path(sys.argv[1]).resolve(), Path(sys.argv[2]).resolve()
    sys.path[:0] = [str(repo), str(Path(__file__).resolve().parents[1] / "tests")]
    from helpers import S3Server, tiny_recipe
    server = S3Server()
    try:
        os.environ.update(server.env, ARTGEN_CACHE=str(out / "cache"))
        fs = server.filesystem()
        fs.mkdir("bkt")
        import artgen
        from artgen.builder import Build, load_recipe
        assert artgen.__file__.startswith(str(repo)), artgen.__file__
        out.mkdir(parents=True, exist_ok=True)
        recipe = load_recipe(tiny_recipe(out / "r.toml", ("table", "storage_furniture"), 2,
                                         seed=3, views=3, size=40, per_shard=3))
        for where, workers in ((str(out / "folder"), 2), ("s3://bkt/b", 1)):
            Build(recipe, where).run(workers=workers, progress=False)
            text = fs.cat_file("bkt/b/index.jsonl").decode() if where.startswith("s3") \
                else (Path(where) / "index.jsonl").read_text()
            pairs = sorted((r["key"], r["sha256"]) for r in map(json.loads, text.splitlines()))
            digest = hashlib.sha256(json.dumps(pairs).encode()).hexdigest()
            print(f"{'url' if where.startswith('s3') else 'folder'}: {len(pairs)} samples, "
                  f"index checksum {digest}")
    finally:
        server.stop()
    return 0


if __name__ == "__main__":
    sys.exit(main())
