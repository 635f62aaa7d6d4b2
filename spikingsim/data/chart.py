"""A generated test chart: the demo's default scene (no download, no licence question)."""
from __future__ import annotations

import torch


def test_chart(height: int = 250, width: int = 400) -> torch.Tensor:
    """Luminance chart float32 ``[H, W]`` in [0, 1]: a horizontal ramp (top third), 8 grey bars
    (middle third) and a Siemens-star-like radial pattern on mid grey (bottom third).

    The ramp shows the rate-vs-luminance curve, the bars its steps, the star spatial resolution.
    """
    if height < 6 or width < 8:
        raise ValueError(f"height, width: chart needs at least 6 x 8 pixels, got {height} x {width}")
    y = torch.arange(height, dtype=torch.float32).view(-1, 1)
    x = torch.arange(width, dtype=torch.float32).view(1, -1)
    img = torch.empty(height, width)
    h3 = height // 3
    img[:h3] = (x / (width - 1)).expand(h3, width)
    bars = torch.floor(x / width * 8) / 7
    img[h3:2 * h3] = bars.expand(h3, width)
    cy, cx = (2 * h3 + height) / 2, width / 2
    ang = torch.atan2(y[2 * h3:] - cy, x - cx)
    r = torch.sqrt((y[2 * h3:] - cy) ** 2 + (x - cx) ** 2)
    star = 0.5 + 0.45 * torch.sign(torch.sin(12 * ang))
    img[2 * h3:] = torch.where(r < (height - 2 * h3) / 2, star, torch.full_like(star, 0.5))
    return img.clamp_(0.0, 1.0)
