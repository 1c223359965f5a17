"""Reproduction of the paper's figures and numbers (``gyro-ident paper``)."""
