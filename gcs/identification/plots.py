"""PNG figures of an identification: measured against simulated response per vehicle
(matplotlib, Agg backend)."""

from __future__ import annotations

import math
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from .fit import LagFit, ThrustFit
from .vehicle import VehicleIdentification


def plot_vehicle(r: VehicleIdentification, path: Path) -> Path:
    """Four panels (pitch tilt theta, roll tilt phi in degrees, yaw rate in deg/s, vertical
    velocity in m/s) over time from the window start (s): measured (solid) and simulated
    from the commands with the fitted model (dashed)."""
    fig, axes = plt.subplots(4, 1, figsize=(9, 10), sharex=True)
    panels: list[tuple[LagFit | ThrustFit, str, float, str]] = [
        (r.pitch, "theta (pitch axis) [deg]", math.degrees(1), f"a_theta {r.pitch.a.text()}"),
        (r.roll, "phi (roll axis) [deg]", math.degrees(1), f"a_phi {r.roll.a.text()}"),
        (r.heading, "yaw rate r [deg/s]", math.degrees(1), f"a_r {r.heading.a.text()}"),
        (r.thrust, "vertical velocity [m/s]", 1.0, f"hover {r.thrust.hover.text()}, slope {r.thrust.slope.text()}"),
    ]
    for ax, (f, label, scale, title) in zip(axes, panels, strict=True):
        ax.plot(f.t, np.asarray(f.measured) * scale, lw=1.2, label="measured")
        if np.any(np.isfinite(f.simulated)):
            vaf = f"VAF {100 * f.vaf:.2f} %" if math.isfinite(f.vaf) else ""
            ax.plot(f.t, np.asarray(f.simulated) * scale, "--", lw=1.0, label=f"fitted model {vaf}")
        ax.set_ylabel(label)
        ax.set_title(title, fontsize=9)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8, loc="upper right")
    axes[-1].set_xlabel("time from the window start [s]")
    fig.suptitle(f"vehicle {r.sysid}: measured vs simulated response")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
