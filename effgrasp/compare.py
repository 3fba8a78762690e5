"""``effgrasp-compare``: two evaluations on the same images, compared image by image (paired).

    effgrasp-compare A B [--names A_NAME B_NAME] [--out DIR] [--json] [--images]
    effgrasp-compare A1 A2 ... -- B1 B2 ...        # several seeds / folds: Ai is paired with Bi, then pooled
    effgrasp-compare "runs/a*" "runs/b*"           # the same: each quoted glob one side, its matches sorted

``A`` and ``B`` are eval (or training) run folders holding a ``predictions.csv`` (`effgrasp.predictions`), or
the files themselves; shell globs work (with ``--`` between the sides), and a quoted glob is expanded here
(sorted), in either form. Each pair must hold the same images (matched by ``path``), else a one-line error
names the first image that differs.

For each pair and for the pool of all pairs (their 2 × 2 tables summed):

- the 2 × 2 table of top-1 decisions: both right, only A right, only B right, both wrong (`paired_table`);
- each side's top-1 with its Wilson 95 % interval (`effgrasp.metrics.rate_with_interval`);
- the difference in top-1, A − B, with **Newcombe's hybrid score interval for paired proportions** (Newcombe
  1998, *Statistics in Medicine* 17:2635–2650, method 10: the two marginal Wilson intervals combined with a
  correction for their correlation; `paired_difference_interval`);
- the **exact McNemar test**: the two-sided binomial test of the only-A count among the discordant images at
  probability ½ (`mcnemar_exact`), i.e. the chance, were A and B equally good, of a split of the discordant
  images at least this uneven;
- with ``--images``, the discordant images by name: those only A gets right and those only B does
  (`discordant_images`), to look at what each side sees that the other misses;
- when both sides' files carry simulated-trial columns (``effgrasp-eval sgt=true``, the demo:
  `effgrasp.predictions.TRIAL_COLUMNS`), the same for the trials: whether each image's executed grasp lifted
  its object (``trial_success``), paired image by image.

Pooling sums the tables, so it treats every (image, pair) as one unit. Over folds (disjoint images) that is
exact; over seeds on the same test images an image counts once per seed, and an image that one setting finds
hard for every seed makes the pooled test somewhat too confident; the per-pair rows show whether the seeds
agree. Output: Markdown on stdout (``--json``: the JSON record instead); ``--out DIR`` writes both,
``compare.md`` and ``compare.json``. The functions are plain, for scripts that pair runs themselves
(`experiments.tables`, `experiments.finetune_vs_scratch`).
"""

from __future__ import annotations

import argparse
import glob
import json
import math
import os
import statistics
import sys
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from effgrasp.errors import USER_ERRORS, InputError
from effgrasp.metrics import rate_with_interval, wilson_interval
from effgrasp.predictions import predictions_file, read_predictions

TABLE_KEYS = ("both", "only_a", "only_b", "neither")


def paired_table(a_correct: Sequence[bool | int], b_correct: Sequence[bool | int]) -> dict[str, int]:
    """The 2 × 2 table of two decisions on the same images, in the same order.

    Returns ``{"both", "only_a", "only_b", "neither", "n"}``: counts of images right for both, for A only, for B
    only, for neither, and the number of images.
    """
    if len(a_correct) != len(b_correct):
        raise ValueError(f"paired decisions need the same images: {len(a_correct)} against {len(b_correct)}")
    table = dict.fromkeys(TABLE_KEYS, 0)
    for a, b in zip(a_correct, b_correct, strict=True):
        table["both" if a and b else "only_a" if a else "only_b" if b else "neither"] += 1
    table["n"] = len(a_correct)
    return table


def pool_tables(tables: Sequence[Mapping[str, int]]) -> dict[str, int]:
    """The sum of 2 × 2 tables (pairs on different folds or seeds), with its ``n``."""
    pooled = {key: sum(int(t[key]) for t in tables) for key in TABLE_KEYS}
    pooled["n"] = sum(pooled.values())
    return pooled


def mcnemar_exact(only_a: int, only_b: int) -> float:
    """Two-sided exact McNemar p-value: ``min(1, 2 · P(X ≤ min(only_a, only_b)))`` for ``X ~ Binomial(only_a +
    only_b, ½)`` (1 without discordant images).

    The binomial sum is exact (integer binomial coefficients, one correctly rounded division at the end), so it
    holds for any count of discordant images; for probability ½ it equals the two-sided binomial test that sums
    the outcomes no likelier than the observed one (``scipy.stats.binomtest``).
    """
    b, c = int(only_a), int(only_b)
    if b < 0 or c < 0:
        raise ValueError(f"discordant counts must be >= 0, got {b} and {c}")
    n, m = b + c, min(b, c)
    term, tail = 1, 0
    for k in range(m + 1):  # C(n, k) by the recurrence C(n, k + 1) = C(n, k) (n - k) / (k + 1)
        tail += term
        term = term * (n - k) // (k + 1)
    return 1.0 if 2 * tail >= 2**n else (2 * tail) / 2**n


def paired_difference_interval(table: Mapping[str, int], z: float = 1.959964) -> tuple[float, float]:
    """95 % interval (for the default ``z``) of the difference ``p_A − p_B`` of two paired proportions.

    Newcombe's hybrid score interval (Newcombe 1998, method 10): with ``e, f, g, h`` = both, only A, only B,
    neither, ``n`` their sum, ``p_A = (e + f) / n``, ``p_B = (e + g) / n`` and the Wilson intervals
    ``(l_A, u_A)``, ``(l_B, u_B)`` of each,

        lower = D − √((p_A − l_A)² − 2φ (p_A − l_A)(u_B − p_B) + (u_B − p_B)²)
        upper = D + √((p_B − l_B)² − 2φ (p_B − l_B)(u_A − p_A) + (u_A − p_A)²),   D = p_A − p_B,

    where φ is the correlation of the two decisions, ``(eh − fg) / √((e+f)(g+h)(e+g)(f+h))``, with ``eh − fg``
    replaced by ``max(eh − fg − n/2, 0)`` when it is positive, and 0 when a margin is empty. It stays inside
    [−1, 1] and is not empty at 0 or n discordant images. ``(−1, 1)`` for ``n = 0``.
    """
    e, f, g, h = (int(table[key]) for key in TABLE_KEYS)
    n = e + f + g + h
    if n == 0:
        return -1.0, 1.0
    p_a, p_b = (e + f) / n, (e + g) / n
    (l_a, u_a), (l_b, u_b) = wilson_interval(e + f, n, z), wilson_interval(e + g, n, z)
    margins = (e + f) * (g + h) * (e + g) * (f + h)
    cross = e * h - f * g
    if cross > 0:
        cross = max(cross - n / 2, 0.0)
    phi = cross / math.sqrt(margins) if margins else 0.0
    difference = p_a - p_b
    low = difference - math.sqrt(max((p_a - l_a) ** 2 - 2 * phi * (p_a - l_a) * (u_b - p_b) + (u_b - p_b) ** 2, 0.0))
    high = difference + math.sqrt(max((p_b - l_b) ** 2 - 2 * phi * (p_b - l_b) * (u_a - p_a) + (u_a - p_a) ** 2, 0.0))
    return max(low, -1.0), min(high, 1.0)


def mcnemar_pairs_needed(difference: float, discordant_rate: float, alpha: float = 0.05, power: float = 0.8) -> int:
    """Image pairs a two-sided McNemar test at level ``alpha`` needs to detect a true difference ``difference``
    (a fraction: 0.03 = 3 points) with probability ``power``, when a fraction ``discordant_rate`` of the images
    is right for exactly one of the two (Connor 1987, *Biometrics* 43:207-211, normal approximation):

        n = (z_{1-α/2} √ψ + z_power √(ψ − δ²))² / δ²,   ψ = discordant_rate, δ = difference (ψ ≥ |δ|).

    The exact test (`mcnemar_exact`) has about that power at that size (tests: 76-81 % for 80 %; the least where
    few images are discordant, about 30, and the exact test is conservative).
    """
    delta, psi = abs(float(difference)), float(discordant_rate)
    if not 0 < delta <= psi <= 1:
        raise ValueError(f"need 0 < |difference| <= discordant_rate <= 1, got {difference} and {discordant_rate}")
    normal = statistics.NormalDist()
    z_alpha, z_power = normal.inv_cdf(1 - alpha / 2), normal.inv_cdf(power)
    return math.ceil((z_alpha * math.sqrt(psi) + z_power * math.sqrt(psi - delta * delta)) ** 2 / delta**2)


def mcnemar_detectable_difference(pairs: int, discordant_rate: float, alpha: float = 0.05,
                                  power: float = 0.8) -> float:
    """The smallest difference (a fraction) that ``pairs`` image pairs detect with probability ``power`` at level
    ``alpha`` (the inverse of `mcnemar_pairs_needed`, by bisection); ``inf`` when not even ``discordant_rate``
    (every discordant image going one way) is in reach."""
    low, high = 1e-6, float(discordant_rate)
    if mcnemar_pairs_needed(high, discordant_rate, alpha, power) > pairs:
        return math.inf
    for _ in range(60):
        middle = 0.5 * (low + high)
        low, high = (middle, high) if mcnemar_pairs_needed(middle, discordant_rate, alpha, power) > pairs else (low, middle)
    return high


def summarize(table: Mapping[str, int]) -> dict[str, Any]:
    """A 2 × 2 table with what it says: each side's top-1 (fraction), the difference A − B with its Newcombe
    interval (``ci95``), and the exact McNemar ``p_value``."""
    n = int(table["n"])
    right_a, right_b = int(table["both"]) + int(table["only_a"]), int(table["both"]) + int(table["only_b"])
    return {**{key: int(table[key]) for key in (*TABLE_KEYS, "n")},
            "correct_a": right_a, "correct_b": right_b,
            "acc_a": right_a / n if n else math.nan, "acc_b": right_b / n if n else math.nan,
            "difference": (right_a - right_b) / n if n else math.nan,
            "ci95": list(paired_difference_interval(table)),
            "p_value": mcnemar_exact(int(table["only_a"]), int(table["only_b"]))}


def decisions_by_path(rows_a: Sequence[Mapping[str, Any]], rows_b: Sequence[Mapping[str, Any]],
                      name_a: str = "A", name_b: str = "B", column: str = "top1_correct"
                      ) -> tuple[list[str], list[int], list[int]]:
    """The images two prediction files share, sorted by ``path``, with each file's decision (0 / 1) on them:
    ``column`` (the top-1's, or ``trial_success``: the simulated trial's).

    Raises `InputError` (one line) naming the first image, in path order, that one file has and the other has
    not, or an image that a file holds twice."""
    tables = []
    for name, rows in ((name_a, rows_a), (name_b, rows_b)):
        by_path: dict[str, int] = {}
        for row in rows:
            if row["path"] in by_path:
                raise InputError(f"{name}: the image {row['path']} appears twice")
            by_path[row["path"]] = int(row[column])
        tables.append(by_path)
    only = sorted(set(tables[0]) ^ set(tables[1]))
    if only:
        first = only[0]
        holder, other = (name_a, name_b) if first in tables[0] else (name_b, name_a)
        raise InputError(f"not the same images: {first} is in {holder} but not in {other} ({len(tables[0])} "
                         f"against {len(tables[1])} images, {len(only)} not in both)")
    paths = sorted(tables[0])
    return paths, [tables[0][p] for p in paths], [tables[1][p] for p in paths]


def aligned_decisions(rows_a: Sequence[Mapping[str, Any]], rows_b: Sequence[Mapping[str, Any]],
                      name_a: str = "A", name_b: str = "B") -> tuple[list[int], list[int]]:
    """The top-1 decisions of two prediction files on the same images, matched by ``path`` (sorted by it); the
    errors of `decisions_by_path`."""
    _, a, b = decisions_by_path(rows_a, rows_b, name_a, name_b)
    return a, b


def discordant_images(paths: Sequence[str], a_correct: Sequence[bool | int],
                      b_correct: Sequence[bool | int]) -> dict[str, list[str]]:
    """``{"only_a": [...], "only_b": [...]}``: the images (``paths``, in their order) that only A, or only B, gets
    right: the two off-diagonal cells of `paired_table`, by name."""
    only_a = [p for p, a, b in zip(paths, a_correct, b_correct, strict=True) if a and not b]
    only_b = [p for p, a, b in zip(paths, a_correct, b_correct, strict=True) if b and not a]
    return {"only_a": only_a, "only_b": only_b}


def compare_predictions(rows_a: Sequence[Mapping[str, Any]], rows_b: Sequence[Mapping[str, Any]],
                        name_a: str = "A", name_b: str = "B") -> dict[str, Any]:
    """`summarize` of the paired table of two prediction files' rows (`effgrasp.predictions.read_predictions`)."""
    return summarize(paired_table(*aligned_decisions(rows_a, rows_b, name_a, name_b)))


def _pair_summaries(files: Sequence[tuple[Path, Path]], rows: Mapping[Path, list], images: bool,
                    column: str) -> dict[str, Any]:
    pairs, tables = [], []
    for file_a, file_b in files:
        paths, a_correct, b_correct = decisions_by_path(rows[file_a], rows[file_b], str(file_a), str(file_b), column)
        table = paired_table(a_correct, b_correct)
        tables.append(table)
        pairs.append({"a": str(file_a), "b": str(file_b), **summarize(table)})
        if images:
            found = discordant_images(paths, a_correct, b_correct)
            pairs[-1].update(only_a_images=found["only_a"], only_b_images=found["only_b"])
    return {"pairs": pairs, "pooled": summarize(pool_tables(tables))}


def compare_runs(runs_a: Sequence[Path | str], runs_b: Sequence[Path | str], images: bool = False) -> dict[str, Any]:
    """Pair ``runs_a[i]`` with ``runs_b[i]`` (run folders or predictions files); every pair's summary and the
    pooled one: ``{"pairs": [{"a", "b", ...summarize}], "pooled": summarize}``, and ``"trials"`` (the same
    record of ``trial_success``) when every file has simulated-trial columns. With ``images`` each pair also
    holds ``"only_a_images"`` and ``"only_b_images"``: the paths of its discordant images (`discordant_images`)."""
    if len(runs_a) != len(runs_b) or not runs_a:
        raise InputError(f"pair each A with one B: got {len(runs_a)} A run(s) and {len(runs_b)} B run(s)")
    files = [(predictions_file(a), predictions_file(b)) for a, b in zip(runs_a, runs_b, strict=True)]
    rows = {file: read_predictions(file) for pair in files for file in pair}
    result = _pair_summaries(files, rows, images, "top1_correct")
    if all(found and "trial_success" in found[0] for found in rows.values()):
        result["trials"] = _pair_summaries(files, rows, images, "trial_success")
    return result


def format_difference(summary: Mapping[str, Any]) -> str:
    """``"+6.0 points (95 % CI -1.6 to 13.4)"``: the difference A − B in percentage points with its interval."""
    low, high = summary["ci95"]
    return f"{100 * summary['difference']:+.1f} points (95 % CI {100 * low:+.1f} to {100 * high:+.1f})"


def format_p(p: float) -> str:
    """``"p = 0.031"``, ``"p = 2.4e-05"`` (three significant digits)."""
    return f"p = {p:.3g}"


def short_names(files: Sequence[str]) -> list[str]:
    """The run folders of prediction files, less the folders they all share: ``[".../ft/fold0/finetune/
    predictions.csv", ".../ft/fold1/finetune/predictions.csv"]`` → ``["fold0/finetune", "fold1/finetune"]`` (one
    file: its folder's name)."""
    folders = [Path(f).parent.parts for f in files]
    shared = 0
    while len(folders) > 1 and all(len(f) > shared + 1 for f in folders) and len({f[shared] for f in folders}) == 1:
        shared += 1
    if len(folders) == 1:
        shared = max(len(folders[0]) - 1, 0)
    return ["/".join(f[shared:]) or str(Path(*f)) for f in folders]


def _table_lines(part: Mapping[str, Any], labels: Sequence[str], names: tuple[str, str], what: str) -> list[str]:
    a, b = names
    lines = [f"| pair | images | both right | only {a} | only {b} | both wrong | {a} {what} | {b} {what} | "
             f"{a} − {b} | exact McNemar |", "|" + "---|" * 10]
    rows = list(zip(labels, part["pairs"], strict=True))
    if len(rows) > 1:
        rows.append((f"**pooled ({len(rows)} pairs)**", part["pooled"]))
    for label, s in rows:
        lines.append(f"| {label} | {s['n']} | {s['both']} | {s['only_a']} | {s['only_b']} | {s['neither']} | "
                     f"{rate_with_interval(s['correct_a'], s['n'])} | {rate_with_interval(s['correct_b'], s['n'])} | "
                     f"{format_difference(s)} | {format_p(s['p_value'])} |")
    return lines


def markdown(result: Mapping[str, Any], names: tuple[str, str] = ("A", "B")) -> str:
    """The comparison as a Markdown table: one row per pair and a pooled row (when there are several pairs);
    a second table for the simulated trials when the result has them."""
    a, b = names
    labels_a = short_names([p["a"] for p in result["pairs"]])
    labels_b = short_names([p["b"] for p in result["pairs"]])
    pair_labels = [f"`{la}` vs `{lb}`" for la, lb in zip(labels_a, labels_b, strict=True)]
    lines = [f"# Paired comparison: {a} against {b}", "", *_table_lines(result, pair_labels, names, "top-1")]
    if "trials" in result:
        lines += ["", "## Simulated grasp trials (the executed grasp lifted its object)", "",
                  *_table_lines(result["trials"], pair_labels, names, "trial success")]
    several = len(pair_labels) > 1
    lines += ["", f"- {a}: " + ", ".join(f"`{p['a']}`" for p in result["pairs"]),
              f"- {b}: " + ", ".join(f"`{p['b']}`" for p in result["pairs"]),
              ("- Top-1 and trial success, each" if "trials" in result else "- Top-1") + " with its Wilson 95 % "
              "interval; the difference with Newcombe's hybrid score interval for paired proportions (1998, method "
              "10); p: exact McNemar test (two-sided binomial test of the discordant images at ½)."]
    if several:
        lines.append("- Pooled: the pairs' tables summed, each (image, pair) one unit (exact over disjoint folds; "
                     "over seeds on the same images somewhat too confident).")
    for title, part in (("The images only one side gets right", result),
                        ("The images only one side's trial lifts", result.get("trials"))):
        if part and any("only_a_images" in p for p in part["pairs"]):
            lines += ["", f"## {title}", ""]
            lines += [line for label, pair in zip(pair_labels, part["pairs"], strict=True)
                      for line in discordant_lines(pair, (a, b), label if several else "")]
    return "\n".join(lines) + "\n"


def discordant_lines(pair: Mapping[str, Any], names: tuple[str, str] = ("A", "B"), label: str = "") -> list[str]:
    """Markdown bullets of a pair's ``only_a_images`` / ``only_b_images`` (``-`` for none), each path less the
    folders all of them share, e.g. ``"- only A (2): x2.png, y3.png"``; ``label`` (a pair's name) goes first."""
    listed = [*pair["only_a_images"], *pair["only_b_images"]]
    shared = os.path.commonpath([str(Path(p).parent) for p in listed]) if listed else ""

    def short(path: str) -> str:
        return os.path.relpath(path, shared) if shared else path

    prefix = f"{label}: " if label else ""
    return [f"- {prefix}only {name} ({len(pair[key])}): " + (", ".join(short(p) for p in pair[key]) or "-")
            for name, key in zip(names, ("only_a_images", "only_b_images"), strict=True)]


def expand(arguments: Sequence[str]) -> list[str]:
    """Arguments with any glob pattern that names no file itself expanded (sorted); a pattern matching nothing
    is an `InputError` naming it."""
    expanded: list[str] = []
    for argument in arguments:
        if glob.has_magic(argument) and not Path(argument).exists():
            matches = sorted(glob.glob(argument))
            if not matches:
                raise InputError(f"{argument}: matches no run folder or predictions file")
            expanded.extend(matches)
        else:
            expanded.append(argument)
    return expanded


def _parser(positional: str, help_text: str) -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="effgrasp-compare", description=__doc__.splitlines()[0])
    parser.add_argument(positional, nargs="+", help=help_text)
    parser.add_argument("--names", nargs=2, default=None, metavar=("A_NAME", "B_NAME"),
                        help="labels of the two sides in the table (default: A B)")
    parser.add_argument("--out", type=Path, default=None, help="write compare.md and compare.json here")
    parser.add_argument("--json", action="store_true", default=None, help="print the JSON record, not Markdown")
    parser.add_argument("--images", action="store_true", default=None,
                        help="also name the images only A and only B get right, per pair")
    return parser


def parse_args(argv: Sequence[str]) -> argparse.Namespace:
    """``A B`` or ``A1 ... -- B1 ...``; the options anywhere (``--`` separates the A runs from the B runs).
    ``a`` and ``b``: each side's arguments as given (`main` expands their quoted globs, `expand`)."""
    argv = list(argv)
    right = None
    if "--" in argv:
        split = argv.index("--")
        argv, right = argv[:split], argv[split + 1 :]
    parser = _parser("runs", "A B, or A1 A2 ... -- B1 B2 ... (run folders or predictions.csv)")
    args = parser.parse_args(argv)
    if right is None:
        if len(args.runs) != 2:
            parser.error(f"got {len(args.runs)} runs: give A B, or A1 A2 ... -- B1 B2 ...")
        args.a, args.b = args.runs[:1], args.runs[1:]
    else:
        more = _parser("b_runs", "the B runs").parse_args(right)
        for key in ("names", "out", "json", "images"):
            if getattr(more, key) is not None:
                setattr(args, key, getattr(more, key))
        args.a, args.b = args.runs, more.b_runs
    args.names = tuple(args.names or ("A", "B"))
    args.json, args.images = bool(args.json), bool(args.images)
    return args


def main(argv: Sequence[str] | None = None) -> int:
    args = parse_args(sys.argv[1:] if argv is None else argv)
    try:
        result = compare_runs(expand(args.a), expand(args.b), images=args.images)
    except USER_ERRORS as err:
        print(f"effgrasp-compare: error: {err}", file=sys.stderr)
        return 2
    result["names"] = list(args.names)
    text = markdown(result, tuple(args.names))
    record = json.dumps(result, indent=2)
    print(record if args.json else text, end="" if not args.json else "\n")
    if args.out is not None:
        args.out.mkdir(parents=True, exist_ok=True)
        (args.out / "compare.md").write_text(text)
        (args.out / "compare.json").write_text(record + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
