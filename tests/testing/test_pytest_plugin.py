from __future__ import annotations

import subprocess
import sys
import textwrap
from pathlib import Path

import pytest
from kit_toys import ToyDomain, exec_compiler, renderer_listing_everything

from pcframework.registry import registry
from pcframework.testing.check import CheckReport

HERE = Path(__file__).parent


def test_importing_the_plugin_loads_nothing_heavy() -> None:
    # The plugin adds nothing to what `import pcframework` (the facade) loads, and
    # never loads torch, stable-baselines3, litellm or the checker.
    code = (
        "import sys, pytest, pcframework\n"
        "before = set(sys.modules)\n"
        "import pcframework.testing.pytest_plugin\n"
        "added = sorted(m for m in set(sys.modules) - before if not m.startswith('_'))\n"
        "heavy = [m for m in ('torch', 'stable_baselines3', 'litellm', 'pcframework.testing.check')"
        " if m in sys.modules]\n"
        "print(added, heavy)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "['pcframework.testing', 'pcframework.testing.pytest_plugin'] []"


def test_the_plugin_is_registered_as_a_pytest11_entry_point() -> None:
    from importlib import metadata

    eps = {ep.name: ep.value for ep in metadata.entry_points(group="pytest11")}
    assert eps.get("pcframework") == "pcframework.testing.pytest_plugin"


def test_pcf_check_domain_returns_the_report_of_a_good_domain(pcf_check_domain) -> None:
    report = pcf_check_domain(
        ToyDomain(), renderer=renderer_listing_everything, compiler=exec_compiler
    )
    assert isinstance(report, CheckReport)
    assert report.ok


def test_pcf_check_domain_fails_the_test_with_the_report(pcf_check_domain) -> None:
    class NoReplies(ToyDomain):
        replies = ()

    with pytest.raises(pytest.fail.Exception) as info:
        pcf_check_domain(
            NoReplies(), tasks=["walk"], renderer=renderer_listing_everything, train_steps=0
        )
    lines = str(info.value).splitlines()
    assert lines[0] == "domain 'toy': 1 problem(s) in 1 of 1 task(s)"
    assert lines[1].startswith("toy/walk: no reference replies")


def test_fake_llm_replays_the_given_replies(fake_llm) -> None:
    pytest.importorskip("pcframework.llm")
    client = fake_llm(["first reply", "second reply"])
    texts = [c.text for c in client.complete([{"role": "user", "content": "hi"}], n=3)]
    assert texts == ["first reply", "second reply", "first reply"]


def test_fake_llm_accepts_reference_replies(fake_llm) -> None:
    pytest.importorskip("pcframework.llm")
    dom = ToyDomain()
    client = fake_llm(dom.reference_replies(dom.tasks()[0]))
    (completion,) = client.complete([{"role": "user", "content": "hi"}])
    assert completion.text == dom.replies[0]


def test_pcf_registry_is_reset_around_the_test(pcf_registry) -> None:
    assert pcf_registry is registry
    pcf_registry.register_domain(ToyDomain())
    assert "toy" in pcf_registry.domains()


def test_the_previous_test_left_the_registry_clean() -> None:
    assert "toy" not in registry.domains()


def test_the_fixtures_work_in_a_fresh_pytest_process(tmp_path: Path) -> None:
    (tmp_path / "test_uses_kit.py").write_text(
        textwrap.dedent(
            f"""
            import sys
            sys.path.insert(0, {str(HERE)!r})
            from kit_toys import ToyDomain, exec_compiler, renderer_listing_everything

            class NoReplies(ToyDomain):
                replies = ()

            def test_good(pcf_check_domain):
                pcf_check_domain(ToyDomain(), renderer=renderer_listing_everything,
                                 compiler=exec_compiler)

            def test_bad(pcf_check_domain):
                pcf_check_domain(NoReplies(), tasks=["walk-b"],
                                 renderer=renderer_listing_everything)
            """
        )
    )
    out = subprocess.run(
        [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", str(tmp_path)],
        capture_output=True,
        text=True,
        cwd=tmp_path,
        timeout=120,
    )
    assert out.returncode == 1, out.stdout + out.stderr
    assert "1 failed, 1 passed" in out.stdout
    assert "toy/walk-b: no reference replies" in out.stdout


def test_pcf_check_domain_accepts_a_registered_name(pcf_check_domain, pcf_registry) -> None:
    pcf_registry.register_domain(ToyDomain())
    report = pcf_check_domain(
        "toy", tasks=["walk"], renderer=renderer_listing_everything, compiler=exec_compiler
    )
    assert report.tasks == ["toy/walk"]
