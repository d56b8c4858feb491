"""The synthetic iCub camera (paper, "Training dataset"; decisions.md "The scene").

- ``kinematics``: the iCub right-arm DH chain, forward kinematics, the eye position.
- ``camera``: the pinhole camera and the 5 x 11 ball positions on the table.
- ``postures``: the 12 x 7 posture table (11 pointing postures + base) and its IK solver.
- ``render``: ball sprites, hand images, the trigger line, jittable image composition.
- ``layouts``: ball layouts, training and test sets.
- ``sheet``: the PNG example sheet of ``jcount scene``.
"""
