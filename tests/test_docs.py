"""The user docs: the config page is the dataclass's own, and every relative link resolves."""

import re

from mjcomm.core import config as C

from .conftest import REPO


def test_config_page_is_generated_from_the_dataclass():
    page = (REPO / "docs" / "config.md").read_text()
    assert page == C.config_markdown(), "regenerate: python -m mjcomm.core.config > docs/config.md"
    for name in C.FIELDS:
        assert f"| `{name}` |" in page


def test_every_relative_link_of_the_readme_and_docs_resolves():
    pages = [REPO / "README.md", *sorted((REPO / "docs").glob("*.md"))]
    broken = []
    for page in pages:
        for target in re.findall(r"\]\(([^)\s]+)\)", page.read_text()):
            if target.startswith(("http://", "https://", "#", "mailto:")):
                continue
            if not (page.parent / target.split("#")[0]).exists():
                broken.append(f"{page.name}: {target}")
    assert not broken, broken


def test_every_mjcomm_import_in_the_readme_and_docs_resolves():
    """Each ``from mjcomm... import NAME`` and ``import mjcomm...`` line of the README's and the
    docs' code names a module and attribute that exist (the layout moved them once)."""
    import importlib
    import importlib.util
    import re

    pattern = re.compile(r"^\s*(?:from (mjcomm[\w.]*) import ([\w, ]+)|import (mjcomm[\w.]*))")
    seen = 0
    for page in [REPO / "README.md", *sorted((REPO / "docs").glob("*.md"))]:
        for line in page.read_text().splitlines():
            m = pattern.match(line)
            if not m:
                continue
            seen += 1
            module = importlib.import_module(m.group(1) or m.group(3))
            for name in (m.group(2) or "").split(","):
                name = name.strip().split(" as ")[0]
                if name:
                    assert hasattr(module, name) or importlib.util.find_spec(
                        f"{module.__name__}.{name}"
                    ), f"{page.name}: {line.strip()}"
    assert seen >= 10
