"""A plug-in whose module cannot be imported (a missing dependency)."""
import crowdsim_test_plugin_missing_dependency  # noqa: F401  (deliberately absent)


def make_detector(*, beam_angles, scan_period, **kwargs):
    raise AssertionError("never reached")
