"""benchmark/results/CLAIMS.md, the paper's claims against our grids: every number it cites is in a committed file
that its row names, every verdict is one of the reading rule's five, and each verdict follows from the diff.md row
that its primary reading names."""

import os
import re
import subprocess

import pytest

from conftest import ROOT, table_cells

RESULTS = os.path.join(ROOT, "benchmark", "results")
VERDICTS = ("reproduced", "not reproduced", "the opposite", "the seeds cannot tell", "not tested")
NUMBER = r"-?\d[\d,]*\.\d+"  # a cited number carries a decimal point (frames, seeds and budgets do not)


def claim_rows(text):
    """(number, claim, primary, ours, verdict, differs, files) of each row of the claims table."""
    rows = []
    for line in text.splitlines():
        if re.match(r"\| \d+ \|", line):
            cells = table_cells(line)
            assert len(cells) == 7, f"row {cells[0]} has {len(cells)} cells, not 7"
            rows.append(cells)
    return rows


# a primary reading's cell: `<grid>/diff.md` ENV · MINE against THEIRS · FRAMES → VERDICT; claimed DIRECTION
PRIMARY = re.compile(
    r"`(?P<file>[^`]+diff\.md)` (?P<env>\S+) · (?P<mine>\S+) against (?P<theirs>\S+) · (?P<frames>[\d,]+) → "
    r"(?P<read>ahead|behind|the seeds cannot tell); claimed (?P<claimed>ahead|behind)"
)
# which verdicts a cell admits: in the claimed direction, against it, or neither
ADMITS = {
    "claimed": ("reproduced", "not reproduced"),
    "against": ("the opposite",),
    "the seeds cannot tell": ("the seeds cannot tell", "not reproduced"),
}


def diff_verdict(path, env, mine, theirs, frames):
    """The verdict of the row of a report.py diff.md for env, mine against theirs, at frames."""
    for line in open(path).read().splitlines():
        cells = table_cells(line)
        if cells[:4] == [env, mine, theirs, frames]:
            return cells[-1]
    raise AssertionError(f"{path} has no row {env} {mine} against {theirs} at {frames}")


def admitted(read, claimed):
    if read.startswith("the seeds cannot tell"):
        return ADMITS["the seeds cannot tell"]
    return ADMITS["claimed" if read == claimed else "against"]


def all_read(reads, claimed):
    """One reading of a claim about every baseline, from its cells: against the claim if one cell is, in the claimed
    direction only if every cell is, else the seeds cannot tell."""
    if any(not read.startswith("the seeds cannot tell") and read != claimed for read in reads):
        return "behind" if claimed == "ahead" else "ahead"
    if all(read == claimed for read in reads):
        return claimed
    return "the seeds cannot tell"


def cited_numbers(cell):
    """The cell's 'mean ± std' pairs, each as written, and its other numbers with a decimal point."""
    pairs = re.findall(rf"{NUMBER} ± {NUMBER}", cell)
    rest = re.sub(rf"{NUMBER} ± {NUMBER}", " ", cell)
    return pairs + re.findall(NUMBER, rest)


def committed(path):
    listed = subprocess.run(
        ["git", "-C", ROOT, "ls-files", "--error-unmatch", os.path.relpath(path, ROOT)], capture_output=True
    )
    return listed.returncode == 0


ROWS = claim_rows(open(os.path.join(RESULTS, "CLAIMS.md")).read())


def test_the_table_has_every_papers_claim_listed_in_the_issue():
    claims = " ".join(row[1] for row in ROWS)
    for words in (
        "Ant-v2",
        "Hopper-v2",
        "Humanoid-v2",
        "HalfCheetah-v2",
        "nearly doubled",
        "Fig. 7(a)",
        "Fig. 7(b)",
        "Fig. 7(c)",
        "Fig. 8",
        "Fig. 9",
        "789 ± 13",
        "759 ± 92",
        "Table 1's other rows",
        "853.74",
        "5.3 times",
    ):
        assert words in claims, words
    assert [int(row[0]) for row in ROWS] == list(range(1, len(ROWS) + 1))


@pytest.mark.parametrize("row", ROWS, ids=[f"claim{row[0]}" for row in ROWS])
def test_every_cited_number_is_in_a_committed_file_that_its_row_names(row):
    number, _, _, ours, verdict, _, files = row
    verdict = verdict.strip("*")
    assert verdict in VERDICTS, f"claim {number}: verdict {verdict!r} is not one of {VERDICTS}"
    paths = [os.path.normpath(os.path.join(RESULTS, name)) for name in re.findall(r"`([^`]+)`", files)]
    numbers = cited_numbers(ours)
    assert paths or (verdict == "not tested" and not numbers), f"claim {number} cites numbers but names no file"
    for path in paths:
        assert os.path.isfile(path) and committed(path), f"claim {number}: {path} is not a committed file"
    texts = [open(path).read() for path in paths]
    for cited in numbers:
        assert any(cited in text for text in texts), f"claim {number}: {cited} is in none of {files}"


def test_the_check_reads_pairs_whole_and_fails_on_a_number_that_is_not_in_the_file():
    assert cited_numbers("ERL-TD 962.3 ± 24.8 against -0.175 and 1.188 [1.161, 1.231], at 20k, 3 seeds") == [
        "962.3 ± 24.8",
        "-0.175",
        "1.188",
        "1.161",
        "1.231",
    ]
    table = open(os.path.join(RESULTS, "mujoco-100k", "paper-steps", "Ant-v4", "table.md")).read()
    assert "962.3 ± 24.8" in table and "962.3 ± 24.9" not in table  # a mistyped std is not found


def test_the_readmes_count_of_verdicts_is_the_tables():
    readme = open(os.path.join(ROOT, "README.md")).read()
    line = " ".join(readme[readme.index("The paper's claims, one row each") :][:700].split())
    counted = {verdict: sum(row[4].strip("*") == verdict for row in ROWS) for verdict in VERDICTS}
    assert f"of {len(ROWS)} quantitative claims" in line
    for verdict, n in counted.items():
        assert re.search(rf"\b{n} (where )?{verdict}\b", line), f"README says another count of '{verdict}' than {n}"


@pytest.mark.parametrize("row", ROWS, ids=[f"claim{row[0]}" for row in ROWS])
def test_every_measured_verdict_follows_from_its_primary_cell(row):
    """A seed-tested verdict names its primary cell; the cell's row in its diff.md says what the row says it says, and
    the verdict is one that the cell admits (issue 51: the verdict from one computed test, not a chosen reading)."""
    number, _, primary, _, verdict, _, files = row
    verdict = verdict.strip("*")
    cells = list(PRIMARY.finditer(primary))  # a claim about every baseline names one cell for each
    if verdict == "not tested" or "speed" in primary:
        assert not cells or verdict != "not tested", f"claim {number}: not tested but a primary cell"
        return
    assert cells, f"claim {number}: verdict {verdict!r} without a primary cell `<grid>/diff.md` ENV · A against B · F"
    for found in cells:
        path = os.path.join(RESULTS, found["file"])
        assert committed(path) and f"`{found['file']}`" in files, f"claim {number}: {found['file']} not committed or named"
        read = diff_verdict(path, found["env"], found["mine"], found["theirs"], found["frames"])
        assert read.startswith(found["read"]), f"claim {number}: the cell reads {read!r}, the row says {found['read']!r}"
    claimed = cells[0]["claimed"]
    read = all_read([found["read"] for found in cells], claimed)
    assert verdict in admitted(read, claimed), f"claim {number}: {verdict!r} does not follow from {read!r}"


def test_the_primary_check_refuses_a_verdict_the_cell_does_not_admit():
    assert admitted("behind", "ahead") == ("the opposite",)
    assert "reproduced" not in admitted("the seeds cannot tell", "ahead")
    assert admitted("ahead", "ahead")[0] == "reproduced"
    # against every baseline: ahead of one and behind another is against the claim; one cell that cannot tell, not it
    assert all_read(["ahead", "behind"], "ahead") == "behind"
    assert all_read(["ahead", "the seeds cannot tell (p 0.12)"], "ahead") == "the seeds cannot tell"
    assert all_read(["ahead", "ahead"], "ahead") == "ahead"
    path = os.path.join(RESULTS, "mujoco-300k", "diff.md")
    assert diff_verdict(path, "Ant-v4", "erltd", "sac-cleanrl", "300,000") == "behind"
    assert diff_verdict(path, "Ant-v4", "erltd", "sac-cleanrl", "50,000").startswith("the seeds cannot tell")
