"""What every figure module shares: saving a figure as PNG and PDF, the cached PD reference."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from pdfe.coupling_manager.references import reference_result  # noqa: E402

DPI = 85


def save(fig, out: Path, name: str) -> list[Path]:
    """Write ``fig`` to ``out/name.png`` and ``out/name.pdf``, close it and return the paths."""
    out.mkdir(parents=True, exist_ok=True)
    files = []
    for ext in ("png", "pdf"):
        f = out / f"{name}.{ext}"
        fig.savefig(f, dpi=DPI)
        files.append(f)
    plt.close(fig)
    return files


def pd_reference(case) -> dict | None:
    """The cached PD reference of ``case`` (computed if missing), or None if it cannot be had."""
    try:
        return reference_result(case, "pd")
    except Exception:  # noqa: BLE001 - a plot without the reference is still useful
        return None
