"""PET units to SUVbw, following QIBA's vendor-neutral rules.

SUVbw = activity concentration [Bq/mL] * body weight [g] / decayed injected dose [Bq].
The factor and the rule used are returned so they can be stored in grid metadata.
Where SUV cannot be computed, the caller keeps Bq/mL and shows the reason.
"""
from __future__ import annotations

import datetime as dt
from dataclasses import dataclass

F18_HALF_LIFE_S = 6586.2


@dataclass
class SuvResult:
    factor: float | None       # multiply stored Bq/mL (after rescale) by this for SUVbw
    units: str                 # "SUVbw" or "BQML"
    rule: str                  # what was applied, or why SUV could not be computed


def _parse_dt(date: str | None, time: str | None) -> dt.datetime | None:
    if not date or not time:
        return None
    time = str(time).strip()
    frac = 0.0
    if "." in time:
        time, f = time.split(".", 1)
        frac = float("0." + f) if f.isdigit() else 0.0
    time = time.ljust(6, "0")
    try:
        base = dt.datetime.strptime(str(date).strip()[:8] + time[:6], "%Y%m%d%H%M%S")
    except ValueError:
        return None
    return base + dt.timedelta(seconds=frac)


def _parse_datetime(value: str | None) -> dt.datetime | None:
    if not value:
        return None
    value = str(value).strip()
    value = value.split("+")[0].split("-")[0] if len(value) > 14 else value
    return _parse_dt(value[:8], value[8:] or "000000")


def suv_factor(ds, acquisition_times: list[str] | None = None) -> SuvResult:
    """SUVbw factor for a PET series from one representative dataset (pydicom Dataset)."""
    units = str(getattr(ds, "Units", "") or "").upper()
    if units == "GML":
        return SuvResult(1.0, "SUVbw", "Units GML: pixel values are already SUVbw")
    if units not in ("BQML", "CNTS"):
        return SuvResult(None, units or "UNKNOWN", f"Units {units or 'missing'}: cannot compute SUVbw")
    scale = 1.0
    if units == "CNTS":
        philips_suv = ds.get((0x7053, 0x1000))
        if philips_suv is not None:
            return SuvResult(float(philips_suv.value), "SUVbw",
                             "Units CNTS with Philips private SUV scale factor (7053,1000)")
        philips_act = ds.get((0x7053, 0x1009))
        if philips_act is None:
            return SuvResult(None, "CNTS", "Units CNTS without Philips scale factors: cannot compute SUVbw")
        scale = float(philips_act.value)
    try:
        weight_g = float(ds.PatientWeight) * 1000.0
        rp = ds.RadiopharmaceuticalInformationSequence[0]
        dose = float(rp.RadionuclideTotalDose)
        half_life = float(rp.RadionuclideHalfLife)
    except (AttributeError, IndexError, TypeError, ValueError, KeyError):
        return SuvResult(None, "BQML", "patient weight, injected dose or half-life missing: kept Bq/mL")
    if not (weight_g > 0 and dose > 0 and half_life > 0):
        return SuvResult(None, "BQML", "patient weight, dose or half-life not positive: kept Bq/mL")
    decay = str(getattr(ds, "DecayCorrection", "START") or "START").upper()
    if decay == "ADMIN":
        return SuvResult(scale * weight_g / dose, "SUVbw", "BQML, DecayCorrection ADMIN: no decay factor")
    injection = _parse_datetime(getattr(rp, "RadiopharmaceuticalStartDateTime", None))
    rule_inj = "RadiopharmaceuticalStartDateTime"
    if injection is None:
        injection = _parse_dt(getattr(ds, "SeriesDate", None), getattr(rp, "RadiopharmaceuticalStartTime", None))
        rule_inj = "RadiopharmaceuticalStartTime on SeriesDate"
    series = _parse_dt(getattr(ds, "SeriesDate", None), getattr(ds, "SeriesTime", None))
    if injection is None or series is None:
        return SuvResult(None, "BQML", "injection or series time missing: kept Bq/mL")
    reference, rule_ref = series, "SeriesTime"
    # QIBA: a series time after the acquisition (re-processing) is not the scan start.
    acq = [_parse_dt(getattr(ds, "AcquisitionDate", None) or getattr(ds, "SeriesDate", None), t)
           for t in (acquisition_times or [getattr(ds, "AcquisitionTime", None)])]
    acq = [a for a in acq if a is not None]
    if acq and min(acq) < series:
        reference, rule_ref = min(acq), "earliest AcquisitionTime (SeriesTime is later)"
    elapsed = (reference - injection).total_seconds()
    if elapsed < 0:
        elapsed += 86400.0  # injection on the day before (date not given with the time)
    decayed = dose * 2.0 ** (-elapsed / half_life)
    return SuvResult(scale * weight_g / decayed, "SUVbw",
                     f"{units}, DecayCorrection {decay}, decay from {rule_inj} to {rule_ref}")
