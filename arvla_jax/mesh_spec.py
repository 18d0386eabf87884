"""The `--mesh` text (`data=4`, `data=2,fsdp=4`), parsed without importing JAX, so the command
line checks it first."""

from __future__ import annotations

from envs.errors import ArvlaError

DATA = "data"  # worlds and batch rows
FSDP = "fsdp"  # parameters and optimizer state split over it (FSDP-style); batch rows split over data x fsdp
MESH_AXES = (DATA, FSDP)


def parse_mesh(text: str) -> dict[str, int | None]:
    """`"data=4"` -> {"data": 4}; `"data"` or `"data=all"` -> {"data": None} (every device);
    `"data=2,fsdp=4"` -> {"data": 2, "fsdp": 4}."""
    axes = {}
    for part in (p.strip() for p in text.split(",") if p.strip()):
        name, _, size = part.partition("=")
        if name not in MESH_AXES:
            raise ArvlaError(f"unknown mesh axis {name!r} in {text!r}; valid axes: {', '.join(MESH_AXES)}")
        if size in ("", "all"):
            axes[name] = None
        elif not size.isdigit() or int(size) < 1:
            raise ArvlaError(f"mesh axis {name!r} needs a device count >= 1 or 'all', got {size!r}")
        else:
            axes[name] = int(size)
    if not axes:
        raise ArvlaError(f"empty mesh {text!r}; give e.g. data=4")
    return axes
