//! `oodtool.Monitor`: [`oodtool::monitor::Monitor`] over a filter's
//! calibration scores, for Python.

use pyo3::prelude::*;
use pyo3::types::PyDict;

use oodtool::monitor::{self as m, Kind, MonitorConfig, MonitorUpdate, Reference};

use crate::{err, usage, Decision, Filter};

/// Watches the filter's guarantee online: a conformal test martingale on
/// smoothed p-values of the executed transitions, one per control step,
/// alarming at 1/delta (false-alarm probability at most delta over the whole
/// deployment under exchangeability), with CUSUM and Shiryaev-Roberts
/// beside it (no such guarantee) and opt-in adaptive conformal inference.
#[pyclass(module = "oodtool")]
pub struct Monitor {
    inner: m::Monitor,
}

/// A monitor's configuration from the keyword arguments of `Monitor`.
#[allow(clippy::too_many_arguments)]
pub(crate) fn config(
    martingale: &str,
    eps: f64,
    jump_rate: f64,
    delta: f64,
    seed: u64,
    reference: &str,
    change_threshold: Option<f64>,
    aci: Option<(f64, f64)>,
) -> PyResult<MonitorConfig> {
    let martingale = match martingale {
        "mixture" => Kind::Mixture,
        "jumper" => Kind::Jumper { rate: jump_rate },
        "power" => Kind::Power { eps },
        other => {
            return Err(usage(format!(
                "martingale={other:?}: \"mixture\", \"jumper\" or \"power\""
            )))
        }
    };
    let reference = match reference {
        "online" => Reference::Online,
        "calibration" => Reference::Calibration,
        other => {
            return Err(usage(format!(
                "reference={other:?}: \"online\" or \"calibration\""
            )))
        }
    };
    let config = MonitorConfig {
        martingale,
        delta,
        seed,
        reference,
        change_threshold,
        aci,
    };
    config.check().map_err(err)?;
    Ok(config)
}

/// The same from a dict of those arguments (`Filter.open(monitor=...)`).
pub(crate) fn config_from_dict(d: &Bound<'_, PyDict>) -> PyResult<MonitorConfig> {
    const KEYS: [&str; 9] = [
        "martingale",
        "eps",
        "jump_rate",
        "delta",
        "seed",
        "reference",
        "change_threshold",
        "aci_gamma",
        "aci_alpha",
    ];
    for key in d.keys() {
        let k: String = key.extract()?;
        if !KEYS.contains(&k.as_str()) {
            return Err(usage(format!(
                "monitor: unknown key `{k}`; the keys are {}",
                KEYS.join(", ")
            )));
        }
    }
    fn get<'py, T: pyo3::FromPyObject<'py>>(
        d: &Bound<'py, PyDict>,
        k: &str,
        default: T,
    ) -> PyResult<T> {
        match d.get_item(k)? {
            Some(v) if !v.is_none() => v.extract(),
            _ => Ok(default),
        }
    }
    let martingale: String = get(d, "martingale", "mixture".to_owned())?;
    let reference: String = get(d, "reference", "online".to_owned())?;
    let aci_gamma: Option<f64> = get(d, "aci_gamma", None)?;
    config(
        &martingale,
        get(d, "eps", 0.5)?,
        get(d, "jump_rate", m::martingale::JUMPER_RATE)?,
        get(d, "delta", 0.01)?,
        get(d, "seed", 0u64)?,
        &reference,
        get(d, "change_threshold", None)?,
        aci_gamma
            .map(|g| Ok::<_, PyErr>((get(d, "aci_alpha", 0.1)?, g)))
            .transpose()?,
    )
}

pub(crate) fn update_dict<'py>(py: Python<'py>, u: &MonitorUpdate) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    d.set_item("t", u.t)?;
    d.set_item("p_value", u.p_value)?;
    d.set_item("martingale", u.martingale)?;
    d.set_item("log_martingale", u.log_martingale)?;
    d.set_item("alarm", u.alarm)?;
    d.set_item("alarm_at", u.alarm_at)?;
    d.set_item("log_cusum", u.log_cusum)?;
    d.set_item("log_shiryaev_roberts", u.log_shiryaev_roberts)?;
    d.set_item("cusum_alarm_at", u.cusum_alarm_at)?;
    d.set_item("shiryaev_roberts_alarm_at", u.shiryaev_roberts_alarm_at)?;
    d.set_item("aci_error", u.aci_error)?;
    d.set_item("aci_alpha", u.aci_alpha)?;
    Ok(d)
}

#[pymethods]
impl Monitor {
    /// A monitor over `filter`'s calibration scores. `martingale` is
    /// "mixture" (default), "jumper" (with `jump_rate`) or "power" (with
    /// `eps`); `reference` "online" (default: valid p-values) or
    /// "calibration"; `aci_gamma` turns on ACI at `aci_alpha`.
    /// `calibration` replaces the filter's calibration scores as the
    /// reference: one statistic per calibration episode (its largest
    /// score, say), when the monitor is fed one statistic per deployment
    /// episode, as steps within an episode are not exchangeable.
    #[new]
    #[pyo3(signature = (filter, *, martingale = "mixture", eps = 0.5, jump_rate = m::martingale::JUMPER_RATE,
                        delta = 0.01, seed = 0, reference = "online", change_threshold = None,
                        aci_gamma = None, aci_alpha = 0.1, calibration = None))]
    #[allow(clippy::too_many_arguments)]
    fn new(
        py: Python<'_>,
        filter: &Filter,
        martingale: &str,
        eps: f64,
        jump_rate: f64,
        delta: f64,
        seed: u64,
        reference: &str,
        change_threshold: Option<f64>,
        aci_gamma: Option<f64>,
        aci_alpha: f64,
        calibration: Option<&Bound<'_, PyAny>>,
    ) -> PyResult<Monitor> {
        let config = config(
            martingale,
            eps,
            jump_rate,
            delta,
            seed,
            reference,
            change_threshold,
            aci_gamma.map(|g| (aci_alpha, g)),
        )?;
        let inner = match calibration {
            None => filter.inner.monitor(config),
            Some(c) => {
                let (values, _) = crate::floats(py, c, "calibration", crate::Want::Any)?;
                m::Monitor::new(&values, config)
            }
        }
        .map_err(err)?;
        Ok(Monitor { inner })
    }

    /// One control step: a `Decision` (its executed transition: the
    /// reference when kept, else the chosen candidate) or a score. Returns
    /// a dict: t, p_value, martingale, log_martingale, alarm, alarm_at,
    /// log_cusum, log_shiryaev_roberts, cusum_alarm_at,
    /// shiryaev_roberts_alarm_at, aci_error, aci_alpha.
    fn update<'py>(
        &mut self,
        py: Python<'py>,
        step: &Bound<'py, PyAny>,
    ) -> PyResult<Bound<'py, PyDict>> {
        let score = if let Ok(d) = step.downcast::<Decision>() {
            let d = d.get();
            match d.chosen {
                None => d.reference_score,
                Some(i) => {
                    let scores = d.candidate_scores.bind(py);
                    scores.get_item(i)?.extract::<f32>()?
                }
            }
        } else {
            step.extract::<f32>()
                .map_err(|_| usage("`step` must be a Decision or a score (a number)"))?
        };
        let u = self.inner.update_score(score);
        update_dict(py, &u)
    }

    /// One step from a p-value computed elsewhere (it must be valid).
    fn update_p_value<'py>(&mut self, py: Python<'py>, p: f64) -> PyResult<Bound<'py, PyDict>> {
        let u = self.inner.update_p_value(p).map_err(err)?;
        update_dict(py, &u)
    }

    /// Starts over (M = 1, no alarm).
    fn reset(&mut self) {
        self.inner.reset();
    }

    /// The whole state as JSON, to save across a reboot.
    fn state(&self) -> String {
        self.inner.state().to_json()
    }

    /// A monitor restored from `state` (JSON from `state()`), over the same
    /// filter's calibration scores.
    #[staticmethod]
    fn restore(filter: &Filter, state: &str) -> PyResult<Monitor> {
        let state = m::MonitorState::from_json(state).map_err(err)?;
        let inner = filter.inner.restore_monitor(state).map_err(err)?;
        Ok(Monitor { inner })
    }

    /// ACI's threshold for the next step (None without ACI).
    #[getter]
    fn aci_tau(&self) -> Option<f32> {
        self.inner.aci_tau()
    }

    fn __repr__(&self) -> String {
        format!("Monitor({})", self.inner.config().martingale.label())
    }
}
