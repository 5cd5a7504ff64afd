"""The controller's settings (mmteleop.control.settings): validation and the certificate."""

from __future__ import annotations

import math

import numpy as np
import pytest

from mmteleop.control.settings import (
    ControllerSettings,
    Gains,
    SingularityDamping,
    TertiaryObjective,
)
from mmteleop.robot.joints import N_INPUTS


def test_singularity_damping_certificate_matches_the_svd() -> None:
    """The certificate (no SVD) never changes lambda_N, also right at sigma_0."""
    rng = np.random.default_rng(2)
    damping = SingularityDamping()
    for i in range(600):
        J_p = rng.normal(size=(3, N_INPUTS))
        if i % 2:  # put the smallest singular value of J_a close to sigma_0
            U, _, Vt = np.linalg.svd(J_p[:, 2:], full_matrices=False)
            sigma = np.array([1.0, 0.5, damping.sigma_0 * (1.0 + rng.normal(scale=1e-5))])
            J_p[:, 2:] = U @ np.diag(sigma) @ Vt
        sigma_min = float(np.linalg.svd(J_p[:, 2:], compute_uv=False).min())
        ratio = sigma_min / damping.sigma_0
        expected = 1e-3 if ratio >= 1.0 else max(
            1e-3, damping.lambda_max * (1.0 - ratio * ratio) ** 2
        )
        assert damping.damping(J_p, 1e-3) == expected


@pytest.mark.parametrize("make", [
    lambda: Gains(kp=-1.0),
    lambda: Gains(ko=math.nan),
    lambda: TertiaryObjective(k_centre=-0.1),
    lambda: TertiaryObjective(fd_step=0.0),
    lambda: SingularityDamping(sigma_0=0.0),
    lambda: SingularityDamping(lambda_max=math.inf),
    lambda: ControllerSettings(damping_p=-1e-3),
    lambda: ControllerSettings(damping_null=math.nan),
])
def test_invalid_settings_are_rejected(make) -> None:  # type: ignore[no-untyped-def]
    with pytest.raises(ValueError):
        make()


def test_defaults_are_the_plain_eq17() -> None:
    settings = ControllerSettings()
    assert not settings.tertiary.enabled
    assert settings.joint_limits is None and settings.velocity_limits is None
    assert settings.singularity is None
