"""The paper's mathematics, pure numpy/scipy (no Zenoh, no I/O).

Modules
-------
equations
    The equations of motion (10)-(11) and their residuals G1, G2 used by (23).
reference
    Tight-tolerance reference integration of (10)-(12) with scipy.
slow_flow
    The modulation equations (50)-(53) in complex-amplitude form, their autonomous
    form after (59), and the reconstruction (55)-(56) with exact derivatives.
identification
    The angular-rate formulas (87) and (88).
"""
