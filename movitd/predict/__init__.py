"""The dissertation's performance model (chapter 5) as a planning tool (`movitd predict`).

A marker or bracelet is placed by limb kinematics (eq 5.2) or directly, projected through the
calibrated camera (pinhole + distortion, eqs 5.4-5.8), its corners disturbed by Gaussian pixel
noise, and solved again with the daemon's own PoseSolver; the spread of the solutions is the
predicted tracking error. Appendix A's closed form gives the same figure for the on-axis case.
"""
