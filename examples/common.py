"""What every example shares: the command line, JSON output and figures.

* :func:`parser`: the flags every script takes, ``--json PATH``, ``--out DIR`` and
  ``--no-plot`` (the simulations also ``--steps N`` and ``--cold``), and
  :func:`json_path` for the JSON's default place, ``<out>/<script>.json``;
* :func:`write_json` (numpy values and non-finite floats made JSON-ready);
* figures: :func:`pyplot` (matplotlib with the Agg backend, or ``None`` with one message
  per run when matplotlib is missing), :data:`LEVEL_COLORS` / :func:`level_color` (one
  fixed colour per priority level, the same in every panel and figure),
  :func:`legend_outside` (legends beside or below the data, never on it), :func:`save`;
* :func:`peer_versions` and :func:`daqp_label`: the versions of the peers behind the
  numbers (DAQP's iteration counts change between its versions).

Nothing here solves anything.
"""

from __future__ import annotations

import argparse
import json
import os
from importlib import metadata
from pathlib import Path

import numpy as np

#: one colour per priority level (matplotlib's tab10 without its grey), level k -> entry k
LEVEL_COLORS = ["#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b",
                "#e377c2", "#bcbd22", "#17becf", "#393b79", "#637939", "#8c6d31"]

#: colours of the solvers compared in the figures (the same in every figure)
SOLVER_COLORS = {"nipm": "#1f77b4", "nipm_step": "#7f7f7f", "paper": "#2ca02c",
                 "daqp": "#d62728", "cascade": "#9467bd", "cpp": "#000000",
                 "eval": "#ff7f0e", "retimed": "#17becf"}


def level_color(k: int) -> str:
    """The colour of priority level ``k`` (0: the trust region or the first level)."""
    return LEVEL_COLORS[k % len(LEVEL_COLORS)]


# ---------------------------------------------------------------------- command line
def parser(doc: str | None, script: str, steps: int | None = None,
           plot_help: str = "save no figure") -> argparse.ArgumentParser:
    """An ``ArgumentParser`` with the flags every example takes.

    Parameters
    ----------
    doc : str
        The script's docstring; its first line describes the script in ``--help``.
    script : str
        The script's name: the JSON goes to ``<out>/<script>.json`` unless ``--json``.
    steps : int, optional
        For the simulations: the default of ``--steps``; also adds ``--cold``.
    plot_help : str
        Help text of ``--no-plot`` (scripts without a figure say so).
    """
    first = (doc or script).strip().splitlines()[0]
    ap = argparse.ArgumentParser(description=first)
    ap.add_argument("--json", default=None, metavar="PATH",
                    help=f"write the summary as JSON here (default: OUT/{script}.json)")
    ap.add_argument("--out", default="out", metavar="DIR",
                    help="folder for the figures (and the JSON unless --json; default: out)")
    ap.add_argument("--no-plot", action="store_true", help=plot_help)
    if steps is not None:
        ap.add_argument("--steps", type=int, default=steps, metavar="N",
                        help=f"control ticks (default {steps})")
        ap.add_argument("--cold", action="store_true",
                        help="no warm start: every HLSP starts from scratch (the paper's setting)")
    ap.set_defaults(script=script)
    return ap


def json_path(args: argparse.Namespace) -> Path:
    """Where the JSON goes: ``--json``, or ``<--out>/<script>.json``."""
    return Path(args.json) if args.json else Path(args.out) / f"{args.script}.json"


def json_ready(obj):
    """numpy scalars and arrays to plain Python, non-finite floats to ``None``."""
    if isinstance(obj, dict):
        return {str(k): json_ready(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [json_ready(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return json_ready(obj.tolist())
    if isinstance(obj, np.generic):
        return json_ready(obj.item())
    if isinstance(obj, float) and not np.isfinite(obj):
        return None
    return obj


def write_json(path: str | os.PathLike, data: dict) -> Path:
    """Write ``data`` as indented JSON (folders created); returns the path."""
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(json_ready(data), indent=1))
    return out


# ---------------------------------------------------------------------- peers
def version(package: str) -> str | None:
    """Installed version of a distribution (``None`` when it is not installed)."""
    try:
        return metadata.version(package)
    except metadata.PackageNotFoundError:
        return None


def peer_versions() -> dict[str, str | None]:
    """Versions of the peers and plotting package behind the numbers and figures."""
    return {name: version(name) for name in ("daqp", "qpsolvers", "clarabel", "matplotlib")}


def versions_line(names=("daqp", "qpsolvers")) -> str:
    """``"peers: daqp 0.11.0, qpsolvers 4.13.0"`` (``not installed`` where missing)."""
    v = peer_versions()
    return "peers: " + ", ".join(f"{n} {v.get(n) or 'not installed'}" for n in names)


def daqp_label(what: str = "hierarchical") -> str:
    """``"DAQP 0.11.0 hierarchical"``: DAQP's numbers move between its versions."""
    v = version("daqp")
    return f"DAQP {v} {what}" if v else f"DAQP {what}"


# ---------------------------------------------------------------------- figures
_PYPLOT_MISSING = False


def pyplot():
    """matplotlib.pyplot with the Agg backend, or ``None`` when matplotlib is missing.

    The "not installed" message is printed once per run, not once per figure.
    """
    global _PYPLOT_MISSING
    try:
        import matplotlib
        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        if not _PYPLOT_MISSING:
            print("matplotlib not installed (pip install -e '.[plot]'): no figures")
        _PYPLOT_MISSING = True
        return None
    return plt


def legend_outside(ax, where: str = "right", **kwargs):
    """A legend beside (``"right"``) or below (``"below"``) the axes, off the data."""
    kwargs.setdefault("fontsize", 7)
    kwargs.setdefault("frameon", False)
    if where == "right":
        return ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), borderaxespad=0.0,
                         **kwargs)
    kwargs.setdefault("ncol", 3)
    return ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.18), borderaxespad=0.0,
                     **kwargs)


def save(fig, path: str | os.PathLike, plt, dpi: int = 90) -> Path:
    """Save ``fig`` (legends outside the axes included) and close it."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=dpi, bbox_inches="tight")
    plt.close(fig)
    return path


def write_outputs(args: argparse.Namespace, data: dict, png_name: str, plot, *plot_args) -> None:
    """Write the JSON (with the peers' versions) and, unless ``--no-plot``, the figure
    ``plot(OUT/png_name, *plot_args)``; print what was written."""
    versions = peer_versions()
    data = {**data, "daqp_version": versions["daqp"], "peer_versions": versions}
    print(f"wrote {write_json(json_path(args), data)}")
    if not args.no_plot:
        png = plot(Path(args.out) / png_name, *plot_args)
        if png is not None:
            print(f"wrote {png}")
