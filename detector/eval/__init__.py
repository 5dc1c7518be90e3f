"""The DROW evaluation protocol (AP, peak-F1, EER), bootstrap intervals over recordings, the streaming runner
that feeds detectors their streams, and crowdsim-eval."""
