"""README.md and docs/*.md: the README is a user's page that starts with the two commands, every relative link and
anchor resolves, every `evaluate.py` command named exists, every `train.py` / `evaluate.py` line composes, and no
page speaks of sessions or issues."""

from __future__ import annotations

import re
import shlex
from pathlib import Path

import pytest

from conftest import CONF_DIR

REPO = Path(CONF_DIR).parent
README = REPO / "README.md"
PAGES = [README, *sorted((REPO / "docs").glob("*.md"))]
TWO_COMMANDS = [
    "```bash",
    'python3 -m venv .venv && .venv/bin/pip install -e ".[dev]" && .venv/bin/python -m fourd.pipeline.quickstart',
    'python3 -m venv .venv && .venv/bin/pip install -e ".[dev]" && .venv/bin/python -m pytest',
    "```",
]
LINK = re.compile(r"\[[^\]]*\]\(([^)\s]+)\)")


def prose(path: Path) -> list[str]:
    """The lines of a Markdown page outside fenced code blocks."""
    lines, fenced = [], False
    for line in path.read_text().splitlines():
        if line.lstrip().startswith("```"):
            fenced = not fenced
            continue
        if not fenced:
            lines.append(line)
    return lines


def slug(heading: str) -> str:
    """GitHub's anchor of a heading: lower case, every character but letters, digits, spaces, hyphens and
    underscores dropped, spaces turned into hyphens."""
    kept = "".join(c for c in heading.strip().lower() if c.isalnum() or c in " -_")
    return kept.replace(" ", "-")


def anchors(path: Path) -> set[str]:
    """Every heading anchor of a page; a repeated heading gets -1, -2, ... as on GitHub."""
    seen: dict[str, int] = {}
    out = set()
    for line in prose(path):
        m = re.match(r"#{1,6}\s+(.*)", line)
        if not m:
            continue
        base = slug(re.sub(r"`", "", m.group(1)))
        n = seen.get(base, 0)
        seen[base] = n + 1
        out.add(base if n == 0 else f"{base}-{n}")
    return out


def test_slug_follows_github():
    # anchors GitHub gives these headings (checked on rendered pages)
    assert slug("1.1 The GRU also reads the part centres") == "11-the-gru-also-reads-the-part-centres"
    assert slug("2026-12-13: the motion encoder's pooling") == "2026-12-13-the-motion-encoders-pooling"
    assert slug("Refitted parts (code_sweeps with usage_weight)") == "refitted-parts-code_sweeps-with-usage_weight"


def test_readme_starts_with_the_two_commands_and_stays_short():
    lines = README.read_text().splitlines()
    assert lines[0] == "# fourd"
    assert [line for line in lines[1:8] if line.strip()][:4] == TWO_COMMANDS
    assert len(lines) <= 250, f"README.md has {len(lines)} lines; the study and the reference belong in docs/"


@pytest.mark.parametrize("page", PAGES, ids=lambda p: p.name)
def test_every_relative_link_and_anchor_resolves(page):
    missing = []
    for line in prose(page):
        for target in LINK.findall(line):
            if re.match(r"[a-z]+:", target):
                continue  # http(s):, mailto:
            file, _, anchor = target.partition("#")
            dest = (page.parent / file).resolve() if file else page
            if not dest.exists():
                missing.append(f"{target}: no file {dest}")
            elif anchor and dest.suffix == ".md" and anchor not in anchors(dest):
                missing.append(f"{target}: no heading with anchor #{anchor} in {dest.name}")
    assert not missing, f"{page.name}: " + "; ".join(missing)


@pytest.mark.parametrize("page", PAGES, ids=lambda p: p.name)
def test_every_named_evaluate_command_exists(page):
    names = {p.stem for p in (Path(CONF_DIR) / "command").glob("*.yaml")}
    unknown = sorted(set(re.findall(r"\bcommand=([A-Za-z0-9_]+)", page.read_text())) - names)
    assert not unknown, f"{page.name} names command={unknown}, which have no conf/command/<name>.yaml"


@pytest.mark.parametrize("page", PAGES, ids=lambda p: p.name)
def test_pages_speak_of_the_project_alone(page):
    found = re.findall(r"(?i)\b(?:sessions? [0-9]+|issues? [0-9]+|this\s+session)\b", page.read_text())
    assert not found, f"{page.name} speaks of {sorted(set(found))}: cite a commit and a date instead"


def command_lines(page: Path) -> list[str]:
    """Every ``python train.py ...`` and ``python evaluate.py ...`` line of a page's code blocks, with its
    continuation lines joined."""
    found, fenced, joined = [], False, ""
    for line in page.read_text().splitlines():
        text = line.strip()
        if text.startswith("```"):
            fenced, joined = not fenced, ""
            continue
        if not fenced:
            continue
        joined += " " + text
        if joined.endswith("\\"):
            joined = joined[:-1]
            continue
        if re.match(r"python (train|evaluate)\.py\b", joined.strip()):
            found.append(" ".join(joined.split()))
        joined = ""
    return found


def conf_example_lines(path: Path) -> list[str]:
    """The example command lines of a config file's comments (``#   python train.py ...``, indented under the
    ``#``), with their continuation lines joined."""
    found, joined = [], ""
    for line in path.read_text().splitlines():
        text = line.strip()
        if not text.startswith("#"):
            joined = ""
            continue
        body = text[1:].strip()
        if joined:
            joined += " " + body
        elif re.match(r"#\s{2,}python (train|evaluate)\.py\b", text):
            joined = body
        else:
            continue
        if joined.endswith("\\"):
            joined = joined[:-1]
            continue
        found.append(" ".join(joined.split()))
        joined = ""
    return found


def compose_failures(lines, compose) -> list[str]:
    """The lines of ``lines`` that Hydra does not compose as written (placeholders such as ``<sdf run>`` read as a
    path), each with its error; sweeps (``-m``) are skipped, since Hydra composes their jobs one at a time."""
    failed = []
    for line in lines:
        words = shlex.split(re.sub(r"<[^>]*>", "placeholder", line), comments=True)
        overrides = words[2:]
        if "-m" in overrides:
            continue
        try:
            compose("train" if words[1] == "train.py" else "evaluate", overrides)
        except Exception as exc:  # noqa: BLE001 - every failure is reported with its line
            failed.append(f"{line}: {type(exc).__name__}: {str(exc).splitlines()[0]}")
    return failed


def test_command_lines_are_found_with_their_continuations(tmp_path):
    page = tmp_path / "page.md"
    page.write_text("text python train.py a=1\n```bash\npython train.py model=sdf \\\n    seed=3  # note\n"
                    "python -m fourd.pipeline.quickstart\npython evaluate.py command=encode\n```\n")
    assert command_lines(page) == ["python train.py model=sdf seed=3 # note", "python evaluate.py command=encode"]


@pytest.mark.parametrize("page", PAGES, ids=lambda p: p.name)
def test_every_train_and_evaluate_line_composes(page, compose):
    """Each command line a page shows composes with Hydra as written: a key the configs do not have, or a group
    option that does not exist, fails here."""
    failed = compose_failures(command_lines(page), compose)
    assert not failed, f"{page.name}: " + "; ".join(failed)


def test_every_example_in_a_config_comment_composes(compose, tmp_path):
    example = tmp_path / "example.yaml"
    example.write_text("# Root:  python train.py model=sdf\n#   python evaluate.py command=encode \\\n"
                       "#       command.sdf=<run>\nname: x  # python train.py model=nothing\n")
    assert conf_example_lines(example) == ["python evaluate.py command=encode command.sdf=<run>"]
    lines = [line for path in sorted(Path(CONF_DIR).rglob("*.yaml")) for line in conf_example_lines(path)]
    assert len(lines) >= 8
    failed = compose_failures(lines, compose)
    assert not failed, "; ".join(failed)
