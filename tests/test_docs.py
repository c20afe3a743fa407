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
