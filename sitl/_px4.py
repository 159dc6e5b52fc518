"""What it takes to start one headless PX4 SIH instance, as PX4's own multi-instance script does.

PX4 v1.16 facts this relies on: ``bin/px4 -i k -d <build>/etc`` started in ``<build>/rootfs/<k>``
runs instance k; ``PX4_SIM_MODEL=sihsim_quadx`` selects the SIH quadcopter (no external
simulator); ``PX4_HOME_LAT/LON/ALT`` set where SIH starts, but are also saved into
``rootfs/<k>/parameters.bson`` and then win over the environment on later launches, so that
file is cleared at every start; ``PX4_PARAM_<NAME>=value`` sets any parameter
(``SDLOG_MODE=-1`` stops the per-run flight log); ``PX4_SIM_SPEED_FACTOR`` runs faster than
real time.
"""

from __future__ import annotations

import math
import os
from collections.abc import Mapping
from pathlib import Path

from sitl._model import Geodetic

PX4_DIR_ENV = "PX4_DIR"
SIH_MODEL = "sihsim_quadx"
NO_PX4_REASON = "no PX4 build: set PX4_DIR to a PX4 v1.16 build folder holding bin/px4"


class Px4NotFound(Exception):
    """No usable PX4 build where one was asked for."""


def find_build(px4_dir: str | os.PathLike[str] | None = None) -> Path:
    """The PX4 build folder (holding ``bin/px4``) from the argument or ``$PX4_DIR``."""
    raw = px4_dir if px4_dir is not None else os.environ.get(PX4_DIR_ENV)
    if raw is None or str(raw) == "":
        raise Px4NotFound(NO_PX4_REASON)
    build = Path(raw).expanduser().resolve()
    binary = build / "bin" / "px4"
    if not build.is_dir():
        raise Px4NotFound(
            f"PX4 build folder {build} does not exist; give --px4-dir (or {PX4_DIR_ENV}) the"
            " build folder holding bin/px4, e.g. PX4-Autopilot/build/px4_sitl_default"
        )
    if not binary.is_file():
        raise Px4NotFound(
            f"{binary} is missing: {build} is not a PX4 SITL build folder"
            " (build one with `make px4_sitl_default` and pass build/px4_sitl_default)"
        )
    if not os.access(binary, os.X_OK):
        raise Px4NotFound(f"{binary} is not executable")
    return build


def instance_dir(build: Path, k: int) -> Path:
    return build / "rootfs" / str(k)


def instance_command(build: Path, k: int) -> list[str]:
    return [str(build / "bin" / "px4"), "-i", str(k), "-d", str(build / "etc")]


def instance_env(
    k: int,
    start: Geodetic,
    *,
    speed: float | None = None,
    params: Mapping[str, float | int] | None = None,
    base: Mapping[str, str] | None = None,
) -> dict[str, str]:
    """The environment for instance k: SIH model, its own home, no flight log."""
    env = dict(os.environ if base is None else base)
    env["PX4_SIM_MODEL"] = SIH_MODEL
    env["PX4_HOME_LAT"] = f"{start.lat_deg:.9f}"
    env["PX4_HOME_LON"] = f"{start.lon_deg:.9f}"
    env["PX4_HOME_ALT"] = f"{start.alt_amsl_m:.3f}"
    env["PX4_PARAM_SDLOG_MODE"] = "-1"
    if speed is not None:
        if not (math.isfinite(speed) and 0.1 <= speed <= 50.0):
            raise ValueError(f"speed factor {speed!r} is not in [0.1, 50]")
        env["PX4_SIM_SPEED_FACTOR"] = f"{speed:g}"
    for name, value in (params or {}).items():
        if not name.isidentifier() or name.upper() != name:
            raise ValueError(f"parameter name {name!r} is not a PX4 parameter name")
        env[f"PX4_PARAM_{name}"] = f"{value:g}" if isinstance(value, float) else str(value)
    return env


def prepare_instance_dir(build: Path, k: int) -> Path:
    """Create ``rootfs/<k>`` and drop saved parameters so this launch's environment wins."""
    work = instance_dir(build, k)
    work.mkdir(parents=True, exist_ok=True)
    for saved in ("parameters.bson", "parameters_backup.bson"):
        (work / saved).unlink(missing_ok=True)
    return work
