"""The one estimate → RateMessage conversion (gyro_ident.protocol.rates)."""

from __future__ import annotations

import json
import math

from gyro_ident.protocol.messages import RateMessage
from gyro_ident.protocol.rates import decode_rate_attachment, encode_rate_attachment, rate_message

FIELDS = dict(gyro_id="g1", seq=3, t=1.5, time_unit="s", omega_z=8e-4, omega_z_rad_s=5.0,
              omega_z_std=1e-7, a1=0.01, a2=1e-3, psi1=0.1, psi2=0.2, sigma2_est=0.0,
              method="kalman(corrected)",
              warnings=[{"code": "sigma2_bias", "severity": "warning", "message": "m",
                         "value": 0.5}],
              omega_z_88=8e-4)


def test_finite_estimate_round_trips() -> None:
    conv = rate_message(FIELDS)
    assert conv.nulled == () and conv.error is None and conv.payload is not None
    assert RateMessage.model_validate_json(conv.payload) == conv.message
    assert json.loads(conv.payload)["omega_z"] == 8e-4


def test_nonfinite_optional_values_become_null_and_are_named() -> None:
    bad = {**FIELDS, "omega_z_88": math.nan, "sigma2_est": math.inf,
           "warnings": [{**FIELDS["warnings"][0], "value": -math.inf}]}  # type: ignore[dict-item]
    conv = rate_message(bad)
    assert conv.payload is not None
    assert set(conv.nulled) == {"omega_z_88", "sigma2_est", "warnings[0].value"}
    data = json.loads(conv.payload)
    assert data["omega_z_88"] is None and data["sigma2_est"] is None
    assert data["warnings"][0]["value"] is None


def test_nonfinite_required_value_is_an_error_not_a_message() -> None:
    conv = rate_message({**FIELDS, "omega_z": math.nan})
    assert conv.message is None and conv.payload is None
    assert conv.error is not None and "omega_z" in conv.error and "not finite" in conv.error
    assert conv.nulled == ("omega_z",)


def test_objects_with_rate_fields_are_accepted() -> None:
    class Est:
        def rate_fields(self) -> dict[str, object]:
            return dict(FIELDS)

    assert rate_message(Est()).message == rate_message(FIELDS).message


def test_latency_attachment_round_trip() -> None:
    data = encode_rate_attachment(1.25, 2.5)
    assert decode_rate_attachment(data) == (1.25, 2.5)
    assert decode_rate_attachment(b"XXXX" + data[4:]) is None
    assert decode_rate_attachment(data[:-1]) is None
