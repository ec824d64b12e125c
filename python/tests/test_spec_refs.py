"""Every section citation of docs/spec.md in the repository resolves to a heading of that file.

Comments cite the specification as `spec` + section sign + number, e.g. "spec S3.2", "spec S11", and in groups such as
"spec S1.4-1.5", "spec S3.0, S5.1" or "spec S1.1/S1.2" (S standing for the section sign here, so that this file does
not cite anything itself). A number N must have a heading line `## N.` in docs/spec.md, a number N.M a heading line
`### N.M`. The document the comments used to cite ("reference" + section sign, a file outside the repository) must no
longer be cited anywhere.

Files: everything `git ls-files` lists (tracked, plus untracked files that are not ignored), except `target/` and
binary files. Needs git and no torch.
"""
from __future__ import annotations

import os
import re
import subprocess

import pytest

SECT = "\u00a7"  # the section sign, spelled out so this file cites nothing
REPO = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
SPEC = os.path.join("docs", "spec.md")

_NUM = r"\d+(?:\.\d+)?"
#: "spec S3.2", then any continuation ", S5.1" / "/S1.2" / " and S4" (section sign required) or a range "-1.5" / "–1.5"
CITATION = re.compile(
    rf"spec {SECT}\s*(?P<first>{_NUM})"
    rf"(?P<rest>(?:\s*(?:,|/|\band\b)\s*{SECT}\s*{_NUM}|\s*[-\u2013]\s*{SECT}?\s*{_NUM})*)")
_REST_NUM = re.compile(_NUM)
OLD_CITATION = "reference " + SECT
HEADING_TOP = re.compile(r"^## (\d+)\.(?:\s|$)")
HEADING_SUB = re.compile(r"^### (\d+\.\d+)(?:\s|$)")


def repo_files(root: str) -> list[str]:
    """Repository-relative paths of the text files to scan."""
    try:
        out = subprocess.run(["git", "ls-files", "-z", "--cached", "--others", "--exclude-standard"], cwd=root,
                             check=True, capture_output=True).stdout
    except (OSError, subprocess.CalledProcessError) as e:
        pytest.skip(f"git ls-files failed in {root}: {e}")
    paths = sorted({p for p in out.decode("utf-8", "surrogateescape").split("\0") if p})
    return [p for p in paths if not (p == "target" or p.startswith("target/"))
            and os.path.isfile(os.path.join(root, p))]


def read_text(path: str):
    """The file's text, or None for a binary file (a NUL byte in the first 8 KiB) or one that is not UTF-8."""
    with open(path, "rb") as f:
        head = f.read(8192)
        if b"\0" in head:
            return None
        data = head + f.read()
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError:
        return None


def spec_sections(spec_path: str) -> set[str]:
    """Section numbers that docs/spec.md has headings for: "3" for `## 3. ...`, "3.2" for `### 3.2 ...`."""
    sections = set()
    with open(spec_path, encoding="utf-8") as f:
        for line in f:
            m = HEADING_TOP.match(line) or HEADING_SUB.match(line)
            if m:
                sections.add(m.group(1))
    return sections


def citations(text: str) -> list[tuple[int, str, list[str]]]:
    """(1-based line, the citation as written, its section numbers) for every spec citation in `text`."""
    out = []
    for m in CITATION.finditer(text):
        nums = [m.group("first")] + _REST_NUM.findall(m.group("rest"))
        out.append((text.count("\n", 0, m.start()) + 1, m.group(0), nums))
    return out


def scan(root: str) -> tuple[list[str], list[str], int]:
    """(unresolved spec citations, remaining old citations, number of spec citations), each entry 'path:line: ...'."""
    sections = spec_sections(os.path.join(root, SPEC))
    bad, old, count = [], [], 0
    for rel in repo_files(root):
        text = read_text(os.path.join(root, rel))
        if text is None:
            continue
        for line, cited, nums in citations(text):
            count += 1
            missing = [n for n in nums if n not in sections]
            if missing:
                bad.append(f"{rel}:{line}: '{cited}' -> no heading for {', '.join(SECT + n for n in missing)}")
        if OLD_CITATION in text:
            for i, line_text in enumerate(text.splitlines(), start=1):
                if OLD_CITATION in line_text:
                    old.append(f"{rel}:{i}: {line_text.strip()[:160]}")
    return bad, old, count


def test_spec_has_numbered_sections():
    path = os.path.join(REPO, SPEC)
    assert os.path.isfile(path), f"{SPEC} is missing"
    sections = spec_sections(path)
    for top in range(1, 12):
        assert str(top) in sections, f"{SPEC} has no heading '## {top}.'"


def test_citation_pattern():
    text = (f"a spec {SECT}3.2: b\n(spec {SECT}11) spec {SECT}1.4\u20131.5 and spec {SECT}4.1-4.2, {SECT}5.3, {SECT}11\n"
            f"spec {SECT}1.1/{SECT}1.2, {SECT}2.1 and spec {SECT}3, 4 layers")
    got = [(line, nums) for line, _, nums in citations(text)]
    assert got == [(1, ["3.2"]), (2, ["11"]), (2, ["1.4", "1.5"]), (2, ["4.1", "4.2", "5.3", "11"]),
                   (3, ["1.1", "1.2", "2.1"]), (3, ["3"])]


def test_every_spec_citation_resolves():
    bad, _, count = scan(REPO)
    if bad:
        print(f"{len(bad)} of {count} spec citations do not resolve to a heading of {SPEC}:")
        print("\n".join(bad))
    assert not bad, f"{len(bad)} unresolved spec citations (of {count}):\n" + "\n".join(bad)


def test_no_citation_of_the_absent_reference_document():
    _, old, _ = scan(REPO)
    if old:
        print(f"{len(old)} lines still cite '{OLD_CITATION}' (a document outside the repository); "
              f"cite '{SPEC}' as 'spec {SECT}N.M' instead:")
        print("\n".join(old))
    assert not old, f"{len(old)} lines cite '{OLD_CITATION}':\n" + "\n".join(old)
