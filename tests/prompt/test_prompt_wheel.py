"""The templates ship in the wheel: build it, install it in a fresh venv, render."""

import shutil
import subprocess
import sys
import textwrap
import venv
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]

RENDER = textwrap.dedent(
    """\
    from importlib import metadata
    from pathlib import Path

    import jinja2

    # Locate the installed templates through the wheel's RECORD, without importing
    # pcframework (its facade needs the full dependency set, which is not installed).
    dist = metadata.distribution("pcframework")
    records = [f for f in dist.files if f.as_posix().startswith("pcframework/templates/")]
    folder = Path(str(dist.locate_file(records[0]))).parent
    assert "site-packages" in str(folder), folder
    env = jinja2.Environment(
        loader=jinja2.ChoiceLoader([
            jinja2.FileSystemLoader(str(folder)),
            jinja2.PrefixLoader({"default": jinja2.FileSystemLoader(str(folder))}),
        ]),
        undefined=jinja2.StrictUndefined,
    )
    context = dict(
        task={"description": "Reach the goal.", "prompt_notes": "", "name": "d/t"},
        domain={"name": "d"}, kind="progress", entry="progress",
        state_fields=[{"name": "x", "type": "int", "description": "cell", "shape": None,
                       "units": None}],
        helpers=[{"name": "gap", "signature": "gap(x: int) -> int", "doc": "Gap."}],
        format_section="FORMAT", extra={}, error="boom", error_type="E", reply="r",
    )
    for name in ("system.j2", "progress.j2", "reward.j2", "repair.j2"):
        text = env.get_template(name).render(**context)
        assert text.strip(), name
    print("rendered", sorted(p.name for p in folder.glob("*.j2")))
    """
)


@pytest.mark.slow
def test_wheel_ships_templates_that_render(tmp_path):
    # Build from a copy, so setuptools' build/ and egg-info never land in the checkout.
    src = tmp_path / "src"
    src.mkdir()
    for name in ("pyproject.toml", "README.md"):
        if (ROOT / name).is_file():
            shutil.copy2(ROOT / name, src / name)
    ignore = shutil.ignore_patterns("__pycache__", "*.pyc")
    for name in ("pcframework", "templates"):
        shutil.copytree(ROOT / name, src / name, ignore=ignore)
    wheels = tmp_path / "wheels"
    subprocess.run(
        [
            sys.executable,
            "-m",
            "pip",
            "wheel",
            "--no-deps",
            "--no-build-isolation",
            "-q",
            "-w",
            str(wheels),
            str(src),
        ],
        check=True,
    )
    [wheel] = wheels.glob("pcframework-*.whl")
    env_dir = tmp_path / "venv"
    venv.EnvBuilder(with_pip=True, system_site_packages=False).create(env_dir)
    py = env_dir / "bin" / "python"
    subprocess.run([py, "-m", "pip", "install", "-q", "--no-deps", str(wheel)], check=True)
    subprocess.run([py, "-m", "pip", "install", "-q", "jinja2>=3.1,<4"], check=True)
    out = subprocess.run([py, "-c", RENDER], capture_output=True, text=True, cwd=tmp_path)
    assert out.returncode == 0, out.stderr
    assert (
        "rendered ['_layout.j2', 'progress.j2', 'repair.j2', 'reward.j2', 'system.j2']"
        in out.stdout
    )
