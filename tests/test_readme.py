"""The README's training snippets run as written (on the tests' shared demo build in
place of out/demo): plain PyTorch DDP through torchrun, Hugging Face `datasets`, webdataset."""
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from conftest import REPO
from shared_builds import shared_build

def snippets() -> list[str]:
    text = (REPO / "README.md").read_text()
    section = text.split("## Training on a build", 1)[1].split("\n## ", 1)[0]
    return re.findall(r"```python\n(.*?)```", section, re.S)


@pytest.fixture(scope="module")
def build(tmp_path_factory):
    return shared_build(tmp_path_factory, "demo")


def run(code: str, build: Path, tmp_path: Path, torchrun: bool = False) -> str:
    script = tmp_path / "snippet.py"
    script.write_text(code.replace('"out/demo', f'"{build}') + "\nprint('snippet ok')\n")
    if torchrun:
        runner = shutil.which("torchrun", path=str(Path(sys.executable).parent))
        cmd = [runner, "--nproc-per-node", "2", "--master-port", "29517", str(script)]
    else:
        cmd = [sys.executable, str(script)]
    out = subprocess.run(cmd, capture_output=True, text=True, timeout=300, cwd=tmp_path)
    assert out.returncode == 0, out.stderr[-3000:]
    return out.stdout


def test_the_readme_has_its_three_training_snippets():
    found = snippets()
    assert len(found) == 3
    assert "LarmShards" in found[0] and "load_dataset" in found[1] and "wds." in found[2]


@pytest.mark.slow
def test_the_ddp_snippet_runs_on_two_ranks(build, tmp_path):
    assert run(snippets()[0], build, tmp_path, torchrun=True).count("snippet ok") == 2


def test_the_datasets_and_webdataset_snippets_run(build, tmp_path):
    for code in snippets()[1:]:
        assert "snippet ok" in run(code, build, tmp_path)
