"""Detector plug-ins for crowdsim's tests (entry points in the group ``crowdsim.detectors``)."""
