"""A result's runs and time series as an :class:`xarray.Dataset`, a NetCDF file or a MATLAB ``.mat`` file.

:func:`result_to_dataset` exports a :class:`~studies.run.campaign_result.CampaignResult`
(whatever produced it): its runs table on dimension ``run`` (every numeric column a variable:
the metrics, the drawn parameters ``p_<name>``; names, status, outcome, seed, draw as
coordinates) and, when the time series were kept, every run's series on ``run`` x ``time``
(:func:`to_dataset`):

===================================  ===================================================================
variable                             content
===================================  ===================================================================
``x`` ... ``root_shear``             the true outputs (:data:`ocp_crane.OUTPUT_LABELS`)
``meas_x`` ... ``meas_w_tip_slope``  what the controller measured
``x_d``, ``x_d_dot``, ``x_d_ddot``   the reference
``u``                                the applied input [N]
``F_trolley``, ``F_dist``            the disturbance at the samples [N]
``compute_time``                     the controller's time per step and run [s]
``state_<label>``                    every plant state (:attr:`ocp_crane.CraneModel.state_labels`)
``sig_<name>``                       the controller's signals (``u_raw``, ...), NaN where a run has none
===================================  ===================================================================

Every variable has a ``units`` attribute (UDUNITS spelling: ``m``, ``m s-1``, ``N``, ``1``)
and a ``long_name``. Per run there are coordinates ``controller``, ``scenario``, ``seed``,
``status`` and ``n_samples``; a run that stopped early (or has no series) is NaN after its
``n_samples`` samples. The dataset's ``provenance`` attribute is the result's provenance as
JSON (configuration hash, seeds, versions, the resolved configuration).

:func:`write_netcdf` writes NetCDF 3 through SciPy (no binary NetCDF library needed): its
integers are 32-bit, so the 32-bit unsigned seeds are stored as exact float64 and turned
back into integers by :func:`load_netcdf`. :func:`write_mat` writes the same variables with
``scipy.io.savemat`` (arrays run x time, names and statuses as cell arrays, a ``units``
struct, the provenance as a string).

What each format needs: NetCDF goes through xarray (and SciPy's NetCDF 3 writer); ``.mat``
through SciPy alone (:func:`export_result` builds the MATLAB file without xarray). Nothing here
imports Gymnasium.
"""

from __future__ import annotations

import contextlib
import json
from pathlib import Path

import numpy as np

__all__ = ["to_dataset", "result_to_dataset", "write_netcdf", "load_netcdf", "write_mat", "export_result",
           "EXPORT_FORMATS", "variable_units"]

#: ``crane compare --export`` formats and their file suffixes.
EXPORT_FORMATS = {"netcdf": ".nc", "mat": ".mat"}

_OUTPUT_UNITS = {"x": ("m", "trolley position"), "x_dot": ("m s-1", "trolley velocity"),
                 "w_tip": ("m", "tip deflection w(L)"), "w_tip_dot": ("m s-1", "tip velocity w_t(L)"),
                 "w_tip_slope": ("1", "tip slope w_y(L)"), "root_shear": ("N", "root shear EI w_yyy(0)")}
_OTHER_UNITS = {"x_d": ("m", "reference position"), "x_d_dot": ("m s-1", "reference velocity"),
                "x_d_ddot": ("m s-2", "reference acceleration"), "u": ("N", "applied trolley force"),
                "F_trolley": ("N", "disturbance force on the trolley"),
                "F_dist": ("N", "total distributed disturbance on the load"),
                "compute_time": ("s", "controller compute time per step and run")}


def variable_units(name: str) -> tuple[str, str]:
    """``(units, long_name)`` of a variable of :func:`to_dataset` (``"1"``: dimensionless)."""
    if name in _OUTPUT_UNITS:
        return _OUTPUT_UNITS[name]
    if name in _OTHER_UNITS:
        return _OTHER_UNITS[name]
    if name.startswith("meas_") and name[5:] in _OUTPUT_UNITS:
        unit, long = _OUTPUT_UNITS[name[5:]]
        return unit, f"measured {long}"
    if name.startswith("state_"):
        label = name[6:]
        if label == "x":
            return "m", "state: trolley position"
        if label == "x_dot":
            return "m s-1", "state: trolley velocity"
        if label.endswith("_dot"):
            return "m s-1", f"state: modal velocity {label}"
        return "m", f"state: modal amplitude {label}"
    if name == "sig_u_raw":
        return "N", "controller input before clipping"
    if name.startswith("sig_"):
        return "unknown", f"controller signal {name[4:]}"
    raise ValueError(f"no variable {name!r} in an exported dataset")


def to_dataset(results, *, provenance: dict | None = None, title: str = "ocp-crane runs"):
    """Runs as one :class:`xarray.Dataset` on ``run`` x ``time`` (see the module docstring).

    Parameters
    ----------
    results : sequence of studies.Result
        At least one; all sampled with the same period (their times are prefixes of the
        longest run's).
    provenance : dict, optional
        Stored as JSON in the ``provenance`` attribute (e.g. a study's manifest).
    title : str
        The ``title`` attribute.

    Returns
    -------
    xarray.Dataset

    Raises
    ------
    ValueError
        No results, or runs with different sample times.
    """
    import xarray as xr

    variables, coords, attrs = _run_columns(results, provenance=provenance, title=title)
    return xr.Dataset(variables, coords=coords, attrs=attrs)


def _run_columns(results, *, provenance, title) -> tuple[dict, dict, dict]:
    """What :func:`to_dataset` lays out, as plain ``{name: (dims, values, attrs)}`` for the data
    variables and the coordinates, and the dataset's attributes: xarray builds a Dataset of them,
    :func:`_save_mat` a MATLAB file without xarray."""
    results = list(results)
    if not results:
        raise ValueError("results is empty: nothing to export")
    longest = max(results, key=lambda r: len(r.time))
    time = np.asarray(longest.time, dtype=float)
    T, R = time.size, len(results)
    for i, r in enumerate(results):
        n = len(r.time)
        if not np.array_equal(np.asarray(r.time), time[:n]):
            raise ValueError(f"run {i} ({r.controller} on {r.scenario}) has other sample times than run "
                             f"{results.index(longest)}: export runs with one period dt together")
    state_labels = tuple(longest.state_labels)
    for i, r in enumerate(results):
        if tuple(r.state_labels) != state_labels:
            raise ValueError(f"run {i} has states {r.state_labels}, not {state_labels}: export runs of one "
                             "plant structure together")

    def grid(get, width=None):
        out = np.full((R, T) if width is None else (R, T, width), np.nan)
        for i, r in enumerate(results):
            v = np.asarray(get(r), dtype=float)
            out[i, :v.shape[0]] = v
        return out

    data = {}
    outputs = grid(lambda r: r.outputs, len(longest.output_labels))
    for j, lab in enumerate(longest.output_labels):
        data[lab] = outputs[:, :, j]
    meas = grid(lambda r: r.measurements, 5)
    for j, lab in enumerate(longest.output_labels[:5]):
        data[f"meas_{lab}"] = meas[:, :, j]
    ref = grid(lambda r: r.reference, 3)
    data.update(x_d=ref[:, :, 0], x_d_dot=ref[:, :, 1], x_d_ddot=ref[:, :, 2])
    data["u"] = grid(lambda r: r.inputs)
    dist = grid(lambda r: r.disturbance, 2)
    data.update(F_trolley=dist[:, :, 0], F_dist=dist[:, :, 1])
    data["compute_time"] = grid(lambda r: r.compute_time)
    states = grid(lambda r: r.states, len(state_labels))
    for j, lab in enumerate(state_labels):
        data[f"state_{lab}"] = states[:, :, j]
    signals = sorted({k for r in results for k in r.signals})
    for key in signals:
        data[f"sig_{key}"] = grid(lambda r: r.signals.get(key, np.full(len(r.time), np.nan)))

    variables = {}
    for name, values in data.items():
        unit, long = variable_units(name)
        variables[name] = (("run", "time"), values, {"units": unit, "long_name": long})
    coords = {
        "time": ("time", time, {"units": "s", "long_name": "sample time t_k = k dt"}),
        "run": ("run", np.arange(R), {"long_name": "run index"}),
        "controller": ("run", np.array([r.controller for r in results], dtype=str), {}),
        "scenario": ("run", np.array([r.scenario for r in results], dtype=str), {}),
        "status": ("run", np.array([r.status for r in results], dtype=str), {}),
        "seed": ("run", np.array([-1 if r.seed is None else int(r.seed) for r in results], dtype=np.int64),
                 {"long_name": "run seed (-1: none)"}),
        "n_samples": ("run", np.array([len(r.time) for r in results], dtype=np.int32),
                      {"long_name": "valid samples of the run (NaN after)"}),
    }
    import ocp_crane

    attrs = {"title": title, "source": f"ocp-crane {ocp_crane.__version__}",
             "Conventions": "CF-1.8",
             "provenance": json.dumps(provenance or {}, default=_json_default, sort_keys=True)}
    return variables, coords, attrs


def _json_default(obj):
    """JSON of the NumPy scalars and arrays a provenance may hold."""
    if isinstance(obj, np.integer):
        return int(obj)
    if isinstance(obj, np.floating):
        return float(obj)
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    return str(obj)


def write_netcdf(dataset, path) -> Path:
    """Write ``dataset`` (from :func:`result_to_dataset` or :func:`to_dataset`) as NetCDF 3
    with xarray's SciPy engine.

    NetCDF 3 has no 64-bit integers: integer variables outside the 32-bit range (the seeds)
    are stored as float64, exact up to 2^53, marked ``integer = 1`` for :func:`load_netcdf`.

    Returns
    -------
    pathlib.Path
        The file.

    Raises
    ------
    ValueError
        If such an integer does not fit a float64 exactly (above 2^53).
    """
    path = Path(path)
    ds = dataset.copy()
    for name in list(ds.variables):
        v = ds[name].values
        if not np.issubdtype(v.dtype, np.integer) or v.size == 0 or \
                (v.min() >= np.iinfo(np.int32).min and v.max() <= np.iinfo(np.int32).max):
            continue
        if np.any(np.abs(v.astype(object)) > 2**53):
            raise ValueError(f"{name} has values above 2^53: they do not fit NetCDF 3 exactly")
        var = (ds[name].dims, v.astype(np.float64), {**ds[name].attrs, "integer": 1})
        ds = ds.assign_coords({name: var}) if name in ds.coords else ds.assign({name: var})
    path.parent.mkdir(parents=True, exist_ok=True)
    with _own_dask_scheduler():
        ds.to_netcdf(path, engine="scipy")
    return path


def _own_dask_scheduler():
    """The arrays are numpy's, but xarray asks dask which scheduler to lock for: a process that
    used a Dask cluster (``--executor dask``) may still name "dask.distributed" without a live
    client, and the export would fail. The synchronous scheduler is the right answer here."""
    try:
        import dask
    except ImportError:
        return contextlib.nullcontext()
    return dask.config.set(scheduler="synchronous")


def load_netcdf(path):
    """Read a file of :func:`write_netcdf` back into a :class:`xarray.Dataset` (integers restored)."""
    import xarray as xr

    ds = xr.load_dataset(path, engine="scipy")
    for name in list(ds.variables):
        if ds[name].attrs.get("integer") == 1:
            attrs = {k: v for k, v in ds[name].attrs.items() if k != "integer"}
            var = (ds[name].dims, ds[name].values.astype(np.int64), attrs)
            ds = ds.assign_coords({name: var}) if name in ds.coords else ds.assign({name: var})
    return ds


def write_mat(dataset, path) -> Path:
    """Write ``dataset`` (from :func:`result_to_dataset` or :func:`to_dataset`) as a MATLAB
    file with :func:`scipy.io.savemat`.

    Every variable is a double array, ``R x T`` for the time series (row ``i`` is run ``i``)
    and ``R x 1`` per run; ``time`` is ``1 x T``; text coordinates (``controller``,
    ``scenario``, ``status``, ...) are cell arrays of strings, integer ones (``seed``, ...)
    integer vectors; ``units`` and ``long_names`` are structs keyed by variable name;
    ``provenance`` is the JSON string.

    Returns
    -------
    pathlib.Path
        The file.
    """
    def columns(names):
        return {n: (dataset[n].dims, dataset[n].values, dict(dataset[n].attrs)) for n in names}

    return _save_mat(columns(dataset.data_vars), columns(dataset.coords), dict(dataset.attrs), path)


def _save_mat(variables: dict, coords: dict, attrs: dict, path) -> Path:
    """:func:`write_mat` of ``{name: (dims, values, attrs)}`` columns (SciPy only, no xarray)."""
    from scipy.io import savemat

    path = Path(path)
    out = {}
    for name, (_, v, _) in coords.items():
        v = np.asarray(v)
        if v.dtype.kind in "UO":
            out[name] = np.array(v.tolist(), dtype=object)
        elif v.dtype.kind in "iu":
            out[name] = v.astype(np.int64)
        else:
            out[name] = v
    for name, (_, v, _) in variables.items():
        out[name] = np.asarray(v)
    out["units"] = {name: a.get("units", "") for name, (_, _, a) in variables.items()}
    if "time" in coords:
        out["units"]["time"] = "s"
    out["long_names"] = {name: a.get("long_name", "") for name, (_, _, a) in variables.items()}
    out["provenance"] = attrs.get("provenance", "{}")
    out["source"] = attrs.get("source", "")
    path.parent.mkdir(parents=True, exist_ok=True)
    savemat(path, out, do_compression=True, long_field_names=True)
    return path


def result_to_dataset(result, *, title: str = "ocp-crane runs"):
    """A result's runs table on ``run`` and, when kept, its time series on ``run`` x ``time``.

    Parameters
    ----------
    result : studies.run.campaign_result.CampaignResult
        Whatever produced it (a study, a campaign, a robustness matrix, a tuning evaluation).
    title : str
        The ``title`` attribute.

    Returns
    -------
    xarray.Dataset
        Numeric columns of the runs table as variables on ``run`` with ``units`` (metrics from
        :data:`studies.metrics.METRICS`, drawn parameters ``p_<name>`` from
        :class:`~ocp_crane.CraneParams`); text columns and ``seed``, ``draw``, ``chunk`` as
        coordinates (the table's ``run`` as ``run_index``); the time series of
        :func:`to_dataset` for the runs that have one (NaN for the others).
    """
    import xarray as xr

    variables, coords, attrs = _result_columns(result, title=title)
    return xr.Dataset(variables, coords=coords, attrs=attrs)


def _result_columns(result, *, title: str) -> tuple[dict, dict, dict]:
    """What :func:`result_to_dataset` lays out, as :func:`_run_columns` does (no xarray)."""
    import ocp_crane

    from ..metrics import METRICS

    df = result.runs.reset_index(drop=True)
    prov = {**result.provenance, "name": result.name, "config": result.config}
    coords = {"run": ("run", np.arange(len(df)), {"long_name": "row of the runs table"})}
    variables = {}
    for col in df.columns:
        v = df[col].to_numpy()
        if v.dtype.kind in "OUSb" or col in ("seed", "draw", "chunk", "run"):
            key = "run_index" if col == "run" else col
            vals = v.astype(str) if v.dtype.kind in "OUS" else v.astype(np.int64)
            coords[key] = ("run", vals, {})
            continue
        if col in METRICS:
            attrs = {"units": _udunits(METRICS[col].unit), "long_name": METRICS[col].label}
        elif col.startswith("p_"):
            attrs = {"units": _param_unit(col[2:]), "long_name": f"drawn plant parameter {col[2:]}"}
        else:
            attrs = {"units": "unknown", "long_name": col}
        variables[col] = ("run", v.astype(float), attrs)
    attrs = {"title": title, "source": f"ocp-crane {ocp_crane.__version__}", "Conventions": "CF-1.8",
             "provenance": json.dumps(prov, default=_json_default, sort_keys=True)}
    keys = list(zip(df["scenario"], df["controller"], df["draw"].astype(int)))
    kept = [result.series[k] for k in keys if k in result.series]
    if not kept:
        return variables, coords, attrs
    series, series_coords, _ = _run_columns(kept, provenance=None, title=title)
    rows = np.array([i for i, k in enumerate(keys) if k in result.series])
    time = series_coords["time"]
    T = len(time[1])
    n_samples = np.zeros(len(df), dtype=np.int32)
    n_samples[rows] = series_coords["n_samples"][1]
    coords["time"] = time
    coords["n_samples"] = ("run", n_samples, series_coords["n_samples"][2])
    for name, (_, values, var_attrs) in series.items():
        full = np.full((len(df), T), np.nan)
        full[rows] = values
        variables[name if name not in variables else f"series_{name}"] = (("run", "time"), full, dict(var_attrs))
    return variables, coords, attrs


def _udunits(unit: str) -> str:
    """A metric's unit (``m²``, ``N²/s``, ``%``, ``-``) in ASCII UDUNITS spelling."""
    u = unit.replace("²", "2").replace("/s", " s-1")
    return {"%": "percent", "-": "1"}.get(u, u)


def _param_unit(name: str) -> str:
    """The unit of a :class:`~ocp_crane.CraneParams` field, from its docstring (``[-]`` -> ``1``)."""
    import re

    from ocp_crane import CraneParams

    m = re.search(rf"^\s*{re.escape(name)} : float\n\s+[^\[]*\[([^\]]+)\]", CraneParams.__doc__ or "", re.M)
    if m is None:
        return "unknown"
    u = m.group(1).replace("^", "").replace("/m2", " m-2").replace("/m^2", " m-2").replace("/m3", " m-3")
    return "1" if u == "-" else u.replace("/s", " s-1")


def export_result(result, path, fmt: str) -> Path:
    """Write a result (:func:`result_to_dataset`) as ``fmt`` (``"netcdf"`` or ``"mat"``) to ``path``.

    Parameters
    ----------
    result : studies.run.campaign_result.CampaignResult
    path : str or Path
        The file; the format's suffix (:data:`EXPORT_FORMATS`) is added if missing.
    fmt : {"netcdf", "mat"}

    Returns
    -------
    pathlib.Path
        The file written.

    Raises
    ------
    ValueError
        For an unknown format.

    ``"netcdf"`` needs xarray (the ``interop`` extra); ``"mat"`` needs only SciPy.
    """
    if fmt not in EXPORT_FORMATS:
        raise ValueError(f"fmt = {fmt!r} is not allowed: must be one of {', '.join(EXPORT_FORMATS)}")
    path = Path(path)
    if path.suffix != EXPORT_FORMATS[fmt]:
        path = path.with_name(path.name + EXPORT_FORMATS[fmt])
    if fmt == "mat":  # SciPy alone: no xarray needed
        return _save_mat(*_result_columns(result, title="ocp-crane runs"), path)
    return write_netcdf(result_to_dataset(result), path)
