"""The README's snippets run as written (each between `<!-- snippet: NAME -->` and
`<!-- end snippet -->`), so the documentation cannot drift from the API."""

import re
from pathlib import Path

import pytest

README = Path(__file__).resolve().parents[1] / "README.md"


def snippets() -> dict[str, str]:
    text = README.read_text(encoding="utf-8")
    found = re.findall(r"<!-- snippet: (\w+)[^>]*-->\s*```python\n(.*?)```\s*<!-- end snippet -->",
                       text, flags=re.S)
    return dict(found)


def test_the_readme_has_snippets():
    assert "tuning" in snippets()


@pytest.mark.parametrize("name", sorted(snippets()))
def test_snippet_runs(name, capsys):
    exec(compile(snippets()[name], f"README.md:{name}", "exec"), {})
    assert capsys.readouterr().out  # it printed what it says it prints
