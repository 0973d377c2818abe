"""The README: its quick start is what CI runs (the test command appears verbatim in .ci/run), it
stays a guide of at most 122 lines (the length of Brax's), and no relative link of it or of docs/*.md is broken."""

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def quick_start_commands() -> list[str]:
    text = (ROOT / "README.md").read_text()
    section = text.split("## Quick start", 1)[1]
    block = re.search(r"```sh\n(.*?)```", section, re.S).group(1)
    return [line for line in block.splitlines() if line.strip()]


def test_quick_start_has_exactly_two_commands_main_job_then_tests():
    commands = quick_start_commands()
    assert len(commands) == 2
    assert "ppo-jax train discrete-bandit" in commands[0]
    assert "pytest" in commands[1]


def test_ci_runs_the_readme_test_command_verbatim():
    ci_lines = (ROOT / ".ci" / "run").read_text().splitlines()
    assert quick_start_commands()[1] in ci_lines


MAX_README_LINES = 122
LINK = re.compile(r"!?\[[^\]]*\]\(\s*<?([^)\s>]+)>?(?:\s+\"[^\"]*\")?\s*\)")


def documents() -> list[Path]:
    return [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]


def without_code(text: str) -> str:
    """The text with fenced blocks and inline code removed (a link inside code is not a link)."""
    text = re.sub(r"^```.*?^```", "", text, flags=re.M | re.S)
    return re.sub(r"`[^`\n]*`", "", text)


def relative_links(text: str) -> list[str]:
    return [t for t in LINK.findall(without_code(text)) if not re.match(r"[a-z][a-z0-9+.-]*:|#", t)]


def anchors(path: Path) -> set[str]:
    """GitHub's heading anchors of a markdown file: lower case, punctuation dropped, spaces as hyphens."""
    headings = re.findall(
        r"^#+\s+(.*?)\s*#*\s*$", re.sub(r"^```.*?^```", "", path.read_text(), flags=re.M | re.S), flags=re.M
    )
    return {re.sub(r"[^\w\- ]", "", h.lower()).replace(" ", "-") for h in headings}


def test_readme_is_a_guide_of_at_most_122_lines():
    lines = (ROOT / "README.md").read_text().splitlines()
    assert len(lines) <= MAX_README_LINES, f"README.md has {len(lines)} lines; at most {MAX_README_LINES}"


def test_every_relative_link_of_the_readme_and_docs_points_at_a_file_that_exists():
    broken = []
    for doc in documents():
        for target in relative_links(doc.read_text()):
            file, _, anchor = target.partition("#")
            path = (doc.parent / file).resolve() if file else doc
            if not path.exists():
                broken.append(f"{doc.relative_to(ROOT)}: {target} (no such file)")
            elif anchor and path.suffix == ".md" and anchor not in anchors(path):
                broken.append(f"{doc.relative_to(ROOT)}: {target} (no such heading)")
    assert not broken, "broken links:\n" + "\n".join(broken)


def test_the_link_check_sees_links_and_only_outside_code():
    text = (
        "see [a](docs/a.md), ![fig](figures/x.png) and [web](https://x.org) [here](#top)\n"
        "```sh\n[b](b.md)\n```\n`[c](c.md)`"
    )
    assert relative_links(text) == ["docs/a.md", "figures/x.png"]
    assert relative_links((ROOT / "README.md").read_text())  # the README links into docs/
