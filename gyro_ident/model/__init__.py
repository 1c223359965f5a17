"""The paper's mathematics, pure numpy/scipy (no Zenoh, no I/O).

Modules
-------
equations
    The equations of motion (10)-(11) and their residuals G1, G2 used by (23).
reference
    Tight-tolerance reference integration of (10)-(12) with scipy.
coefficients
    The coefficients k1, m, K1, K2 of the slow flow (50)-(53): the one function that
    computes them.
slow_flow
    The modulation equations (50)-(53) in complex-amplitude form, their autonomous
    form after (59), and the reconstruction (55)-(56) with exact derivatives.
nonresonant
    The non-resonant solution (17)-(22) with exact derivatives.
steady_solve
    The steady states (60)-(63): residuals, every branch at a point, its stability.
resonance
    Resonance curves: all steady states along a sweep of σ1, σ2 or any parameter.
folds
    Coexisting states, the fold margin, the critical damping.
steady_state
    The three above in one namespace (the earlier import path).
special_cases
    Cases 2, 3 and 5: (74)-(75), (76)-(81), (86).
accuracy
    The accuracy measure (23) for approximate and numerical solutions.
demodulation
    Harmonic least-squares amplitude and phase of a sampled motion.
validity
    Where the multiple-scales solution holds, measured against (10)-(11).
identification
    The angular-rate formulas (87) and (88).
"""
