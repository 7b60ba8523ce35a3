"""PET units to SUVbw, following QIBA's vendor-neutral rules.

SUVbw = activity concentration [Bq/mL] * body weight [g] / decayed injected dose [Bq].
The header is first normalised (``PetHeader``, from a pydicom dataset or a dcmjs-style JSON
instance), then ``suv_factor`` applies the rules. The factor and the rule used are returned
so they can be stored in grid metadata; where SUV cannot be computed, the caller keeps Bq/mL
and shows the reason.
"""
from __future__ import annotations

import datetime as dt
from dataclasses import dataclass, field

F18_HALF_LIFE_S = 6586.2
# Plausible header values (outside them SUV is not computed: values stay Bq/mL, with a
# warning naming the tag): a patient, a clinical or research dose, a PET nuclide.
WEIGHT_RANGE_KG = (1.0, 500.0)
DOSE_RANGE_BQ = (1e4, 1e11)
HALF_LIFE_RANGE_S = (10.0, 1e7)
MAX_DECAY_HALF_LIVES = 8.0      # a scan this long after the injection is a wrong date
CLOCK_SKEW_S = 300.0            # an injection "after" the scan by this much is clock skew


@dataclass
class SuvResult:
    factor: float | None       # multiply stored values (after rescale) by this for SUVbw
    units: str                 # "SUVbw", or the units kept
    rule: str                  # what was applied, or why SUV could not be computed


@dataclass
class PetHeader:
    """The header fields SUV needs, whatever the source."""
    units: str = ""
    decay_correction: str = "START"
    weight_kg: float | None = None
    dose_bq: float | None = None
    half_life_s: float | None = None
    injection_datetime: str | None = None   # RadiopharmaceuticalStartDateTime
    injection_time: str | None = None       # RadiopharmaceuticalStartTime
    series_date: str | None = None
    series_time: str | None = None
    acquisition_date: str | None = None
    acquisition_times: list = field(default_factory=list)
    philips_suv_factor: float | None = None       # (7053,1000) SUVScaleFactor
    philips_activity_factor: float | None = None  # (7053,1009) ActivityConcentrationScaleFactor


def _num(v):
    try:
        f = float(str(v).strip())
    except (TypeError, ValueError):
        return None
    return f if f == f else None


def _str(v):
    return None if v is None or str(v).strip() == "" else str(v).strip()


def header_from_dataset(datasets) -> PetHeader:
    """PetHeader from the pydicom datasets of one series (acquisition times from all)."""
    ds = datasets[0]
    rp = None
    seq = getattr(ds, "RadiopharmaceuticalInformationSequence", None)
    if seq:
        rp = seq[0]
    def priv(tag):
        el = ds.get(tag)
        return _num(el.value) if el is not None else None
    return PetHeader(
        units=str(getattr(ds, "Units", "") or "").upper(),
        decay_correction=str(getattr(ds, "DecayCorrection", "") or "START").upper(),
        weight_kg=_num(getattr(ds, "PatientWeight", None)),
        dose_bq=_num(getattr(rp, "RadionuclideTotalDose", None)) if rp else None,
        half_life_s=_num(getattr(rp, "RadionuclideHalfLife", None)) if rp else None,
        injection_datetime=_str(getattr(rp, "RadiopharmaceuticalStartDateTime", None)) if rp else None,
        injection_time=_str(getattr(rp, "RadiopharmaceuticalStartTime", None)) if rp else None,
        series_date=_str(getattr(ds, "SeriesDate", None)), series_time=_str(getattr(ds, "SeriesTime", None)),
        acquisition_date=_str(getattr(ds, "AcquisitionDate", None)),
        acquisition_times=[t for t in (_str(getattr(d, "AcquisitionTime", None)) for d in datasets) if t],
        philips_suv_factor=priv((0x7053, 0x1000)), philips_activity_factor=priv((0x7053, 0x1009)))


def header_from_json(instances: list[dict]) -> PetHeader:
    """PetHeader from dcmjs-style JSON instances (keywords as keys, radiopharmaceutical flattened)."""
    x = instances[0]
    philips = x.get("PhilipsPETPrivateGroup") or {}
    return PetHeader(
        units=str(x.get("Units", "")).upper(),
        decay_correction=str(x.get("DecayCorrection", "START") or "START").upper(),
        weight_kg=_num(x.get("PatientWeight")), dose_bq=_num(x.get("RadionuclideTotalDose")),
        half_life_s=_num(x.get("RadionuclideHalfLife")),
        injection_datetime=_str(x.get("RadiopharmaceuticalStartDateTime")),
        injection_time=_str(x.get("RadiopharmaceuticalStartTime")),
        series_date=_str(x.get("SeriesDate")), series_time=_str(x.get("SeriesTime")),
        acquisition_date=_str(x.get("AcquisitionDate")),
        acquisition_times=[t for t in (_str(i.get("AcquisitionTime")) for i in instances) if t],
        philips_suv_factor=_num(philips.get("SUVScaleFactor")),
        philips_activity_factor=_num(philips.get("ActivityConcentrationScaleFactor")))


def parse_dicom_datetime(date: str | None, time: str | None) -> dt.datetime | None:
    """DICOM DA + TM (HHMMSS.FFFFFF, parts may be missing) to a datetime."""
    if not date or not time:
        return None
    time = time.strip()
    whole, _, frac = time.partition(".")
    whole = whole.ljust(6, "0")
    try:
        base = dt.datetime.strptime(date.strip()[:8] + whole[:6], "%Y%m%d%H%M%S")
    except ValueError:
        return None
    micro = int((frac + "000000")[:6]) if frac.isdigit() else 0
    return base + dt.timedelta(microseconds=micro)


def _parse_dt_value(value: str | None) -> dt.datetime | None:
    """DICOM DT (YYYYMMDDHHMMSS.FFFFFF&ZZXX) to a naive datetime."""
    if not value:
        return None
    v = value.strip()
    for sign in ("+", "-"):
        if sign in v[8:]:
            v = v[:8] + v[8:].split(sign)[0]
    return parse_dicom_datetime(v[:8], v[8:] or "000000")


def suv_factor(h: PetHeader) -> SuvResult:
    """SUVbw factor and the rule applied (QIBA; Philips private factors for CNTS)."""
    units = h.units
    if units == "GML":
        return SuvResult(1.0, "SUVbw", "Units GML: pixel values are already SUVbw")
    if units not in ("BQML", "CNTS"):
        return SuvResult(None, units or "UNKNOWN", f"Units {units or 'missing'}: cannot compute SUVbw")
    scale = 1.0
    if units == "CNTS":
        if h.philips_suv_factor and h.philips_suv_factor > 0:
            return SuvResult(h.philips_suv_factor, "SUVbw",
                             "Units CNTS with Philips private SUV scale factor (7053,1000)")
        if not (h.philips_activity_factor and h.philips_activity_factor > 0):
            return SuvResult(None, "CNTS", "Units CNTS without Philips scale factors: cannot compute SUVbw")
        scale = h.philips_activity_factor  # counts -> Bq/mL, then as BQML
    if not (h.weight_kg and h.weight_kg > 0):
        return SuvResult(None, "BQML", "patient weight missing or not positive: kept Bq/mL")
    if not (h.dose_bq and h.dose_bq > 0 and h.half_life_s and h.half_life_s > 0):
        return SuvResult(None, "BQML", "injected dose or half-life missing: kept Bq/mL")
    implausible = _implausible(h)
    if implausible:
        return SuvResult(None, "BQML", f"{implausible}: kept Bq/mL")
    weight_g = h.weight_kg * 1000.0
    if h.decay_correction == "ADMIN":
        return SuvResult(scale * weight_g / h.dose_bq, "SUVbw", f"{units}, DecayCorrection ADMIN: no decay")
    if h.decay_correction not in ("START", "NONE"):
        return SuvResult(None, "BQML", f"DecayCorrection {h.decay_correction}: cannot compute SUVbw")
    series = parse_dicom_datetime(h.series_date, h.series_time)
    acq = [a for a in (parse_dicom_datetime(h.acquisition_date or h.series_date, t)
                       for t in h.acquisition_times) if a is not None]
    if series is None:
        return SuvResult(None, "BQML", "series date/time missing: kept Bq/mL")
    # QIBA: the scan start is the series time, unless the series time lies after the
    # acquisition (re-processed series): then the earliest acquisition time.
    reference, ref_rule = series, "SeriesTime"
    if acq and min(acq) < series:
        reference, ref_rule = min(acq), "earliest AcquisitionTime (SeriesTime is later)"
    injection = _parse_dt_value(h.injection_datetime)
    inj_rule = "RadiopharmaceuticalStartDateTime"
    if injection is None:
        injection = parse_dicom_datetime(h.series_date, h.injection_time)
        inj_rule = "RadiopharmaceuticalStartTime on SeriesDate"
        if injection is not None and injection > reference:
            injection -= dt.timedelta(days=1)  # injected the day before the scan
            inj_rule += " (previous day)"
    if injection is None:
        return SuvResult(None, "BQML", "injection time missing: kept Bq/mL")
    elapsed = (reference - injection).total_seconds()
    if elapsed < -CLOCK_SKEW_S:
        return SuvResult(None, "BQML", f"the injection ({inj_rule}) is {-elapsed / 3600:.1f} h after the "
                         "scan start: implausible, kept Bq/mL")
    if elapsed > MAX_DECAY_HALF_LIVES * h.half_life_s:
        return SuvResult(None, "BQML", f"the scan starts {elapsed / h.half_life_s:.1f} half-lives after the "
                         f"injection ({inj_rule}): implausible, kept Bq/mL")
    decayed = h.dose_bq * 2.0 ** (-max(elapsed, 0.0) / h.half_life_s)
    return SuvResult(scale * weight_g / decayed, "SUVbw",
                     f"{units}, DecayCorrection {h.decay_correction}, decay from {inj_rule} to {ref_rule}")


def _implausible(h: PetHeader) -> str | None:
    """Which SUV input lies outside what a PET scan can have, named by its tag."""
    checks = (("PatientWeight", h.weight_kg, WEIGHT_RANGE_KG, "kg"),
              ("RadionuclideTotalDose", h.dose_bq, DOSE_RANGE_BQ, "Bq"),
              ("RadionuclideHalfLife", h.half_life_s, HALF_LIFE_RANGE_S, "s"))
    for tag, value, (lo, hi), unit in checks:
        if not lo <= value <= hi:
            return f"{tag} {value:g} {unit} is implausible (expected {lo:g} to {hi:g} {unit})"
    return None
