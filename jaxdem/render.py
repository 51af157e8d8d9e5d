"""``jaxdem render FILE.gsd``: a picture of a frame, or an animation of a trajectory.

Contract
--------
* :func:`psi6` is the local hexatic order parameter of 2D disks,
  psi6_j = (1/n_j) sum_k exp(6 i theta_jk) over the n_j neighbours k closer
  than ``cutoff`` (default 1.4 d, the first minimum of g(r) in the dense
  fluid), theta_jk the angle of x_k - x_j; |psi6_j| = 1 on a perfect
  triangular lattice, small in a fluid.  Host-side NumPy, O(N) with a cell
  grid (:func:`jaxdem.space.neighbour_pairs_np`); 0 for a disk with no neighbour.
* :func:`render` draws one frame (disks of their diameter, periodic box) as a
  PNG, coloured by ``speed`` (|v| in sqrt(psi)), ``theta`` (a thermal
  channel's temperature) or ``psi6`` (|psi6|), or all frames as a GIF with
  matplotlib's Pillow writer (no other dependency).  Reading needs ``gsd``.
"""

from __future__ import annotations

import numpy as np

from .space import neighbour_pairs_np

__all__ = ["psi6", "render", "COLORS"]

#: What ``render`` can colour the disks by.
COLORS = ("speed", "theta", "psi6")


def psi6(positions, box_length, cutoff: float = 1.4):
    """Complex psi6 of every disk (see the module docstring), shape (N,)."""
    pos = np.asarray(positions, np.float64)
    n = pos.shape[0]
    i, j, d = neighbour_pairs_np(pos, box_length, cutoff)
    phase = np.exp(6j * np.arctan2(d[:, 1], d[:, 0]))      # angle of x_j - x_i; +pi for j's view
    total = np.zeros(n, np.complex128)
    count = np.zeros(n)
    np.add.at(total, i, phase)
    np.add.at(total, j, phase)        # exp(6i(theta + pi)) = exp(6i theta)
    np.add.at(count, i, 1.0)
    np.add.at(count, j, 1.0)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(count > 0, total / np.maximum(count, 1.0), 0.0)


def _values(frame, color, channel):
    L = float(frame.configuration.box[0])
    pos = np.asarray(frame.particles.position, np.float64)[:, :2] + 0.5 * L
    if color == "speed":
        vel = frame.particles.velocity
        values = np.zeros(len(pos)) if vel is None else np.hypot(vel[:, 0], vel[:, 1])
        return pos, L, values, "|v| / sqrt(psi)"
    if color == "theta":
        theta = frame.log.get("particles/theta")
        if theta is None:
            raise ValueError("color: this trajectory has no thermal channels (theta)")
        theta = np.asarray(theta)
        theta = theta.reshape(len(pos), -1)        # GSD keeps one channel as (N,)
        if not 0 <= channel < theta.shape[1]:
            raise ValueError(f"channel must be in [0, {theta.shape[1] - 1}], got {channel}")
        return pos, L, theta[:, channel], f"theta (channel {channel})"
    return pos, L, np.abs(psi6(np.mod(pos, L), L)), "|psi6|"


def _draw(ax, pos, L, values, diameter, vmin, vmax, cmap):
    import matplotlib.pyplot as plt
    from matplotlib.collections import PatchCollection

    circles = [plt.Circle((x, y), 0.5 * dia) for (x, y), dia in zip(pos, diameter)]
    patches = PatchCollection(circles, cmap=cmap, edgecolor="k", linewidth=0.2)
    patches.set_array(values)
    patches.set_clim(vmin, vmax)
    ax.add_collection(patches)
    ax.add_patch(plt.Rectangle((0, 0), L, L, fill=False, color="crimson", lw=1.0))
    ax.set_xlim(-0.6, L + 0.6)
    ax.set_ylim(-0.6, L + 0.6)
    ax.set_aspect("equal")
    ax.set_xticks([])
    ax.set_yticks([])
    return patches


def render(path, out=None, frame: int = -1, color: str = "speed", channel: int = 0,
           animate: bool = False, fps: float = 10.0, dpi: int = 110) -> str:
    """Draw ``frame`` of the GSD trajectory ``path`` to ``out`` (PNG; default next to
    the input), or every frame as a GIF with ``animate``.  Returns the file written."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from .trajectory import require_gsd

    if color not in COLORS:
        raise ValueError(f"color must be one of {', '.join(COLORS)}, got {color!r}")
    hoomd = require_gsd()
    out = out or str(path).rsplit(".", 1)[0] + (".gif" if animate else ".png")
    try:
        traj = hoomd.open(name=str(path), mode="r")
    except (OSError, RuntimeError) as exc:
        raise ValueError(f"render: cannot read {str(path)!r} as GSD ({exc})") from None
    with traj:
        if len(traj) == 0:
            raise ValueError(f"render: {str(path)!r} has no frames")
        indices = list(range(len(traj))) if animate else [frame]
        try:
            frames = [traj[k] for k in indices]
        except IndexError:
            raise ValueError(f"render: {str(path)!r} has {len(traj)} frames, no frame {frame}") \
                from None
    data = [_values(f, color, channel) for f in frames]
    every = np.concatenate([v for _, _, v, _ in data])
    vmin, vmax = (0.0, 1.0) if color == "psi6" else (float(every.min()), float(every.max()))
    cmap = "coolwarm" if color == "theta" else "viridis"
    fig, ax = plt.subplots(figsize=(5.5, 5))
    label = data[0][3]

    def draw(k):
        ax.clear()
        pos, L, values, _ = data[k]
        dia = frames[k].particles.diameter
        dia = np.ones(len(pos)) if dia is None else np.asarray(dia)
        patches = _draw(ax, pos, L, values, dia, vmin, vmax, cmap)
        step = frames[k].configuration.step
        ax.set_title(f"{label}; N = {len(pos)}, L = {L:.3g} d, step {step}", fontsize=9)
        return patches

    patches = draw(0)
    fig.colorbar(patches, ax=ax, shrink=0.8, label=label)
    try:
        if animate:
            from matplotlib.animation import FuncAnimation, PillowWriter

            anim = FuncAnimation(fig, draw, frames=len(frames), blit=False)
            anim.save(out, writer=PillowWriter(fps=fps), dpi=dpi)
        else:
            fig.savefig(out, dpi=dpi)
    except OSError as exc:
        raise ValueError(f"out: cannot write {out!r} ({exc.strerror or exc})") from None
    finally:
        plt.close(fig)
    return out
