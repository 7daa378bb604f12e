"""The reference data (``geo_transfer/results/paper_tables.yaml``) against the paper's own LaTeX source.

``../shared/paper/paper.tex`` (beside the project, like the real data slices) is read where it exists: each of
the three tables the YAML holds is found by its ``\\label``, its ``tabular`` is split into rows (``\\\\``) and cells
(``&``), the markup is stripped (``\\textbf``, ``\\cite``, ``\\gls``, ``$...$``), and every heading,
row label and value is compared with the YAML's. A value or label typed into the YAML by hand that differs from
the paper's text fails here. The parser itself is checked on a small table written below.
"""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from geo_transfer.results.paper import load_paper_tables

_ENV = re.compile(r"\\(begin|end)\{(table\*?)\}")
_NUMBER = re.compile(r"-?\d+(?:\.\d+)?")


# --- a small LaTeX reader: enough of the language for the paper's tables -----------------------------------------


def braced(text: str, start: int) -> tuple[str, int]:
    """The content of the brace group opening at ``text[start]`` (nested groups kept) and the index after it."""
    if text[start] != "{":
        raise ValueError(f"expected '{{' at {start}: {text[start:start + 30]!r}")
    depth = 0
    for i in range(start, len(text)):
        if text[i] == "{" and text[i - 1] != "\\":
            depth += 1
        elif text[i] == "}" and text[i - 1] != "\\":
            depth -= 1
            if depth == 0:
                return text[start + 1 : i], i + 1
    raise ValueError(f"unbalanced braces from {start}")


def strip_comments(tex: str) -> str:
    """LaTeX without ``%`` comments (an escaped ``\\%`` stays)."""
    return re.sub(r"(?<!\\)%.*", "", tex)


def acronyms(tex: str) -> dict[str, str]:
    """``\\newacronym{key}{short}{long}`` definitions: key -> short form."""
    found = {}
    for match in re.finditer(r"\\newacronym\s*", tex):
        key, at = braced(tex, match.end())
        short, _ = braced(tex, at)
        found[key] = short
    return found


def plain(text: str, glossary: dict[str, str]) -> str:
    """The text a reader sees: commands that only style or refer (``\\textbf``, ``\\cite``, ``\\gls``) resolved or
    dropped, math reduced to its symbols, whitespace collapsed."""
    text = re.sub(r"\\cite\{[^}]*\}", "", text)
    text = re.sub(r"\\gls(pl)?\*?\{([^}]*)\}", lambda m: glossary[m.group(2)] + ("s" if m.group(1) else ""), text)
    text = re.sub(r"\$([^$]*)\$", r"\1", text)
    text = text.replace(r"\pm", "±").replace(r"\times", "×").replace("~", " ")
    while True:  # styling commands, innermost first
        styled = re.sub(r"\\(textbf|textit|emph|mathbf|mathrm|text)\{([^{}]*)\}", r"\2", text)
        if styled == text:
            break
        text = styled
    text = re.sub(r"\\(small|scriptsize|footnotesize|centering)\b", "", text)
    text = re.sub(r"\\([#%&_])", r"\1", text)  # escaped characters
    return " ".join(text.split())


def table_float(tex: str, label: str) -> str:
    """The ``table`` (or ``table*``) environment that holds ``\\label{label}``."""
    at = tex.index(f"\\label{{{label}}}")
    begins = [m for m in _ENV.finditer(tex, 0, at) if m.group(1) == "begin"]
    end = next(m for m in _ENV.finditer(tex, at) if m.group(1) == "end")
    return tex[begins[-1].start() : end.end()]


def read_table(tex: str, label: str) -> dict:
    """``{caption, rows}`` of the table labelled ``label``: rows of cells of its ``tabular``, as plain text;
    horizontal rules, spanning group headings (``\\multicolumn``) and empty rows left out."""
    tex = strip_comments(tex)
    glossary = acronyms(tex)
    body = table_float(tex, label)
    caption, _ = braced(body, body.index(r"\caption") + len(r"\caption"))
    start = body.index(r"\begin{tabular}")
    _, after_spec = braced(body, body.index("{", start + len(r"\begin{tabular}")))
    tabular = body[after_spec : body.index(r"\end{tabular}")]
    rows = []
    for line in re.split(r"\\\\", tabular):
        line = re.sub(r"\\(hline|toprule|midrule|bottomrule)\b", "", line)
        if not line.strip() or r"\multicolumn" in line:
            continue
        rows.append([plain(cell, glossary) for cell in re.split(r"(?<!\\)&", line)])
    return {"caption": plain(caption, glossary), "rows": rows}


def list_entries(rows: list[list[str]], metric_names: set[str]) -> tuple[list[str], list[tuple[str, str]]]:
    """``(heading, [(label, value)])`` of a list table: each column headed by a metric's name holds values, the
    column before it their labels; a table of several such pairs (``Previous Methods | SED | Our Models | SED``) is
    read pair by pair, top to bottom, rows with an empty label left out."""
    heading, *body = rows
    pairs = [(i - 1, i) for i, head in enumerate(heading) if head in metric_names]
    entries = [(row[lab], row[val]) for lab, val in pairs for row in body if row[lab]]
    return heading, entries


SAMPLE = r"""
\newacronym{vit}{ViT}{vision-transformer}
\begin{table}[ht]
\caption{A \gls{vit} table: $8$ rows, \textbf{bold} best. % a comment
}
\begin{tabular}{|c|c|c|c|}
\hline
    \textbf{Old} & \textbf{SED} & \textbf{\# New} & \textbf{SED} \\ \hline
    A \cite{a} & 1.5 & B & \textbf{0.25} \\ \hline
\multicolumn{4}{|c|}{\textbf{Group}} \\
 & & C&0.3\\\hline
\end{tabular}
\label{tab:sample}
\end{table}
"""


def test_the_reader_on_a_table_written_here():
    table = read_table(SAMPLE, "tab:sample")
    assert table["caption"] == "A ViT table: 8 rows, bold best."
    assert table["rows"] == [["Old", "SED", "# New", "SED"], ["A", "1.5", "B", "0.25"], ["", "", "C", "0.3"]]
    heading, entries = list_entries(table["rows"], {"SED"})
    assert entries == [("A", "1.5"), ("B", "0.25"), ("C", "0.3")]


# --- the paper against the YAML ---------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def paper_tex(shared_paper: Path) -> str:
    return shared_paper.read_text()


def _value(text: str, scale: float) -> str:
    """A printed value without its unit suffix: ``60M`` is 60 (the YAML holds millions where ours is scaled by
    1e-6); anything else must be a bare number."""
    suffix = "M" if scale == 1e-6 else ""
    match = re.fullmatch(rf"({_NUMBER.pattern}){suffix}", text)
    assert match, f"{text!r} is not a number{' with the suffix ' + suffix if suffix else ''}"
    return match.group(1)


@pytest.mark.paper
def test_tables_are_in_the_papers_order(paper_tex):
    tables = load_paper_tables()
    assert list(tables) == sorted(tables, key=lambda label: paper_tex.index(f"\\label{{{label}}}"))


@pytest.mark.paper
@pytest.mark.parametrize("label", ["tab:models", "tab:prev"])
def test_list_tables_equal_the_papers_text(paper_tex, label):
    table = load_paper_tables()[label]
    assert table.checked
    parsed = read_table(paper_tex, label)
    [metric] = table.metrics.values()
    heading, entries = list_entries(parsed["rows"], {metric.paper})
    assert list(table.header) == heading
    ours = [(v.row, v.printed) for v in table.values]
    assert ours == [(row, _value(value, metric.scale)) for row, value in entries]


@pytest.mark.paper
def test_the_ablation_equals_the_papers_text(paper_tex):
    table = load_paper_tables()["tab:ablation"]
    assert table.checked
    parsed = read_table(paper_tex, "tab:ablation")
    heading, *body = parsed["rows"]
    assert list(table.header) == heading
    (row_key, row_order), (column_key, column_order) = table.rows, table.columns
    assert [row[0] for row in body] == list(table.row_labels)
    metrics = list(table.metrics)  # the caption's "T/R": shift, then angle
    printed = {}
    for key, row in zip(row_order, body, strict=True):
        for column, cell in zip(column_order, row[1:], strict=True):
            values = [part.strip() for part in cell.split("/")]
            assert len(values) == len(metrics) and all(_NUMBER.fullmatch(v) for v in values), cell
            printed.update({(key, column, m): v for m, v in zip(metrics, values, strict=True)})
    ours = {(v.match[row_key], v.match[column_key], v.metric.key): v.printed for v in table.values}
    assert ours == printed and len(ours) == 32
