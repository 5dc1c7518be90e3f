"""Tracking by detection and its scores against exact identities (issue 25): numpy, scipy, filterpy and trackeval,
never torch.

* :mod:`detector.track.kalman`: :class:`~detector.track.kalman.Tracker`, a constant-velocity Kalman filter per
  track (filterpy) with Hungarian assignment (scipy), for the detections of any detector of the protocol;
* :mod:`detector.track.scoring`: HOTA / CLEAR / identity through ``trackeval`` and the velocity error, with
  don't-care persons handled as the detection protocol handles them;
* :mod:`detector.track.files`: the ``frame,id,x,y,vx,vy,score`` CSV files of tracks and ground truth.
"""
