"""A detection's sigma_px is the size of its corners' error, not just proportional to it: over 20 noisy
frames of a 105 px marker the corners' RMS error per coordinate was 1.34x the RMS sigma_px (measured,
noise 12 grey levels; the rest is the renderer's own bias). The guard: within 0.8-2x. A corner
variance taken at the edge points' centroid instead of at the corner would read 2.6x small."""

from __future__ import annotations

import numpy as np

from test_corner_checks import marker  # noqa: F401  (the fixture)


def test_sigma_px_is_the_corners_error_per_coordinate_within_a_factor_of_2(marker):  # noqa: F811
    img, det = marker
    sigmas, errors = [], []
    for seed in range(20):
        rng = np.random.default_rng(seed)
        noisy = np.clip(img.image + rng.normal(0, 12, img.image.shape), 0, 255).astype(np.uint8)
        (found,) = det.detect(noisy)
        sigmas.append(found.sigma_px)
        errors.append((found.image - img.corners_px).ravel())
    ratio = np.sqrt(np.mean(np.square(errors))) / np.sqrt(np.mean(np.square(sigmas)))
    assert 0.8 < ratio < 2.0, ratio
