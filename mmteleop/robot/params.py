"""Robot parameters: the lengths of Table 1 and the offset ``a`` of eq. 5."""

from __future__ import annotations

import math
import sys
from dataclasses import asdict, dataclass, fields
from pathlib import Path

from mmteleop.exceptions import ParamsError

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib


def assets_dir() -> Path:
    """Folder holding the robot's URDF and parameter file.

    In a source checkout (editable install) this is the top-level ``assets/``;
    in a wheel the same folder is packaged as ``mmteleop/_assets``.
    """
    package = Path(__file__).resolve().parent.parent
    packaged = package / "_assets"
    if packaged.is_dir():
        return packaged
    return package.parent / "assets"


DEFAULT_PARAMS_PATH = assets_dir() / "robot.toml"
DEFAULT_URDF_PATH = assets_dir() / "mm_robot.urdf"


@dataclass(frozen=True)
class RobotParams:
    """Dimensions of the mobile manipulator, all in metres.

    Attributes:
        h: Table 1 row 1 ``d``: height of the first arm joint above the ground.
        l_T: Table 1 row 2 ``a``.
        l_b: Table 1 row 3 ``d``.
        l_1a: Table 1 row 4 ``a``.
        l_1b: Table 1 row 5 ``a`` (entered as ``-l_1b``).
        l_2: Table 1 row 6 ``d``.
        l_3: Table 1 row 8 ``d``.
        a: Eq. 5: distance from the platform's axle centre forward to ``O_r``.
    """

    h: float
    l_T: float
    l_b: float
    l_1a: float
    l_1b: float
    l_2: float
    l_3: float
    a: float

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                raise ParamsError(f"robot parameter {f.name!r} must be a number, got {value!r}")
            if not math.isfinite(value) or value < 0.0 or value > 10.0:
                raise ParamsError(
                    f"robot parameter {f.name!r} must be finite and in [0, 10] m, got {value!r}"
                )

    def as_dict(self) -> dict[str, float]:
        """The parameters as a plain ``{name: metres}`` dictionary."""
        return {k: float(v) for k, v in asdict(self).items()}

    @classmethod
    def from_toml(cls, path: str | Path) -> RobotParams:
        """Load parameters from a TOML file with exactly the keys of this class.

        Raises:
            ParamsError: the file is missing, not TOML, or has missing/unknown keys.
        """
        path = Path(path)
        try:
            data = tomllib.loads(path.read_text(encoding="utf-8"))
        except FileNotFoundError:
            raise ParamsError(f"robot parameter file not found: {path}") from None
        except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError) as exc:
            raise ParamsError(f"cannot read robot parameter file {path}: {exc}") from None
        names = [f.name for f in fields(cls)]
        missing = [n for n in names if n not in data]
        unknown = [k for k in data if k not in names]
        if missing or unknown:
            raise ParamsError(
                f"{path}: expected keys {names}; missing {missing}, unknown {unknown}"
            )
        return cls(**{n: data[n] for n in names})


def default_params() -> RobotParams:
    """The embedded default robot (``assets/robot.toml``)."""
    return RobotParams.from_toml(DEFAULT_PARAMS_PATH)
