"""Suite-wide markers: ``bf16`` tests run only where this CPU has bf16 convolutions."""

from __future__ import annotations

import pytest

from sdqn_torchrl.modules.low_precision import bf16_conv_supported, bf16_unsupported_reason


def pytest_collection_modifyitems(config, items):
    # one probe for the whole session (cached); the reason names the missing CPU features
    if bf16_conv_supported():
        return
    skip = pytest.mark.skip(reason=f"no bf16 convolutions on this CPU: {bf16_unsupported_reason()}")
    for item in items:
        if item.get_closest_marker("bf16") is not None:
            item.add_marker(skip)
