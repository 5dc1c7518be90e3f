"""crowdsim.sensor.scanner: ScannerSpec's fields as from_dict and replace check them. Oracle: the refusals'
messages (a replaced field is refused naming the fields that replaced it; a bad spot_rays or beam_divergence
is named) and the spot's ray count as sweep_offsets reads it; what a spec measures: test_measurement.py."""
from __future__ import annotations

import pytest

from crowdsim.sensor.measurement import sweep_offsets
from crowdsim.sensor.scanner import ScannerSpec

DROW = ScannerSpec()


def test_old_mixed_pixel_fields_are_refused_naming_the_new_ones():
    for old in ("mixed_pixels", "mixed_pixel_threshold", "mixed_pixel_subrays"):
        with pytest.raises(ValueError) as e:
            ScannerSpec.from_dict({"base": "drow", old: 5}, source="old.toml")
        msg = str(e.value)
        assert msg.startswith("old.toml") and old in msg
        assert all(f in msg for f in ("echoes", "spot_rays", "echo_separation", "reference_reflectivity"))


def test_spec_spot_rays_field():
    assert DROW.spot_rays == 3
    for bad in (4, 0, True, 2.0):
        with pytest.raises(ValueError, match="spot_rays"):
            DROW.replace(spot_rays=bad)
    spec = ScannerSpec.from_dict({"base": "drow", "spot_rays": 7})
    assert spec.spot_rays == 7 and len(sweep_offsets(spec)) == 7
    assert sweep_offsets(DROW.ideal()) is None
    with pytest.raises(ValueError, match="beam_divergence"):
        DROW.replace(beam_divergence=1.0)
