//! The monitor handle: the filter's guarantee watched online
//! (`oodtool::monitor::Monitor`), one executed transition per step.

use std::ffi::c_char;

use oodtool::monitor::{Kind, Monitor, MonitorConfig, MonitorState, MonitorUpdate, Reference};

use crate::filter::{OodDecision, OodFilter};
use crate::{guard, put, slice, write_message, Fail, OodStatus};

/// A monitor over a filter's calibration scores. One thread at a time.
pub struct OodMonitor {
    monitor: Monitor,
    last_error: String,
}

/// Which martingale a monitor bets with.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum OodMartingale {
    /// The simple mixture of power martingales over eps in (0, 1].
    Mixture = 0,
    /// The Simple Jumper, with `jump_rate`.
    Jumper = 1,
    /// The power martingale, with `eps`.
    Power = 2,
}

/// How a monitor bets and alarms. Start from `ood_monitor_config_default()`.
#[repr(C)]
#[derive(Debug, Clone, Copy)]
pub struct OodMonitorConfig {
    /// An `OodMartingale`.
    pub martingale: u32,
    pub eps: f64,
    pub jump_rate: f64,
    /// The martingale alarms at 1/delta: under exchangeability, with
    /// probability at most delta over the whole deployment.
    pub delta: f64,
    pub seed: u64,
    /// false: p-values against the calibration scores and every earlier
    /// score (independent and uniform under exchangeability, as the alarm's
    /// guarantee needs); true: against the calibration scores alone.
    pub calibration_only: bool,
    /// CUSUM and Shiryaev-Roberts alarm level (no Ville guarantee); 0 for
    /// the default, 10^4.
    pub change_threshold: f64,
    /// Adaptive conformal inference's step size; 0 leaves it off.
    pub aci_gamma: f64,
    pub aci_alpha: f64,
}

/// The defaults: the simple mixture, delta 0.01, seed 0, online p-values,
/// no ACI.
#[no_mangle]
pub extern "C" fn ood_monitor_config_default() -> OodMonitorConfig {
    OodMonitorConfig {
        martingale: OodMartingale::Mixture as u32,
        eps: 0.5,
        jump_rate: oodtool::monitor::martingale::JUMPER_RATE,
        delta: 0.01,
        seed: 0,
        calibration_only: false,
        change_threshold: 0.0,
        aci_gamma: 0.0,
        aci_alpha: 0.1,
    }
}

/// What one step did. Step numbers count from 1; 0 means "not yet".
#[repr(C)]
#[derive(Debug, Clone, Copy, Default)]
pub struct OodMonitorUpdate {
    pub t: u64,
    pub p_value: f64,
    /// ln M_t (M_t itself may overflow a double).
    pub log_martingale: f64,
    /// The martingale has reached 1/delta; the alarm stays raised until
    /// `ood_monitor_reset`.
    pub alarm: bool,
    pub alarm_at: u64,
    pub log_cusum: f64,
    pub log_shiryaev_roberts: f64,
    pub cusum_alarm_at: u64,
    pub shiryaev_roberts_alarm_at: u64,
    /// With ACI, the level of the next step; NaN without.
    pub aci_alpha: f64,
}

impl From<MonitorUpdate> for OodMonitorUpdate {
    fn from(u: MonitorUpdate) -> Self {
        OodMonitorUpdate {
            t: u.t,
            p_value: u.p_value,
            log_martingale: u.log_martingale,
            alarm: u.alarm,
            alarm_at: u.alarm_at.unwrap_or(0),
            log_cusum: u.log_cusum,
            log_shiryaev_roberts: u.log_shiryaev_roberts,
            cusum_alarm_at: u.cusum_alarm_at.unwrap_or(0),
            shiryaev_roberts_alarm_at: u.shiryaev_roberts_alarm_at.unwrap_or(0),
            aci_alpha: u.aci_alpha.unwrap_or(f64::NAN),
        }
    }
}

pub(crate) fn config(c: &OodMonitorConfig) -> Result<MonitorConfig, Fail> {
    const MIXTURE: u32 = OodMartingale::Mixture as u32;
    const JUMPER: u32 = OodMartingale::Jumper as u32;
    const POWER: u32 = OodMartingale::Power as u32;
    let martingale = match c.martingale {
        MIXTURE => Kind::Mixture,
        JUMPER => Kind::Jumper { rate: c.jump_rate },
        POWER => Kind::Power { eps: c.eps },
        other => {
            return Err(Fail::new(
                OodStatus::Usage,
                format!("config.martingale {other} is not an OodMartingale"),
            ))
        }
    };
    let config = MonitorConfig {
        martingale,
        delta: c.delta,
        seed: c.seed,
        reference: if c.calibration_only {
            Reference::Calibration
        } else {
            Reference::Online
        },
        change_threshold: (c.change_threshold != 0.0).then_some(c.change_threshold),
        aci: (c.aci_gamma != 0.0).then_some((c.aci_alpha, c.aci_gamma)),
    };
    config.check()?;
    Ok(config)
}

/// A new monitor over `filter`'s calibration scores (`config` NULL for the
/// defaults). Free it with `ood_monitor_free`; it does not borrow the
/// filter.
///
/// # Safety
///
/// `filter` is NULL or a live handle from `ood_filter_open`; `config` is
/// NULL or points to an `OodMonitorConfig`; `out` is NULL or writable.
#[no_mangle]
pub unsafe extern "C" fn ood_monitor_new(
    filter: *const OodFilter,
    config_in: *const OodMonitorConfig,
    out: *mut *mut OodMonitor,
) -> OodStatus {
    let defaults = ood_monitor_config_default();
    // SAFETY: the caller promises NULL or a valid config.
    let c = unsafe { config_in.as_ref() }.unwrap_or(&defaults);
    // SAFETY: the caller promises NULL or a live filter handle.
    unsafe {
        crate::filter::with_filter(filter, |h| {
            let monitor = h.filter.monitor(config(c)?)?;
            let handle = Box::new(OodMonitor {
                monitor,
                last_error: String::new(),
            });
            // SAFETY: the caller promises `out` NULL (refused) or writable.
            put(out, Box::into_raw(handle), "out")
        })
    }
}

/// A new monitor over `n_reference` reference values in place of a
/// filter's calibration scores: one statistic per calibration episode (its
/// largest score, say), when the monitor is fed one statistic per
/// deployment episode, since steps within an episode are not exchangeable.
///
/// # Safety
///
/// `reference` is NULL or holds `n_reference` readable floats; `config` is
/// NULL or points to an `OodMonitorConfig`; `out` is NULL or writable.
#[no_mangle]
pub unsafe extern "C" fn ood_monitor_new_with_reference(
    reference: *const f32,
    n_reference: usize,
    config_in: *const OodMonitorConfig,
    out: *mut *mut OodMonitor,
) -> OodStatus {
    let defaults = ood_monitor_config_default();
    // SAFETY: the caller promises NULL or a valid config.
    let c = unsafe { config_in.as_ref() }.unwrap_or(&defaults);
    guard(
        |_| {},
        || {
            // SAFETY: the caller promises `n_reference` readable floats.
            let values = unsafe { slice(reference, n_reference, "reference")? };
            let monitor = Monitor::new(values, config(c)?)?;
            let handle = Box::new(OodMonitor {
                monitor,
                last_error: String::new(),
            });
            // SAFETY: the caller promises `out` NULL (refused) or writable.
            unsafe { put(out, Box::into_raw(handle), "out") }
        },
    )
}

/// Frees a monitor (NULL is ignored).
///
/// # Safety
///
/// `monitor` is NULL or came from `ood_monitor_new` or
/// `ood_monitor_restore`, and is freed once.
#[no_mangle]
pub unsafe extern "C" fn ood_monitor_free(monitor: *mut OodMonitor) {
    if !monitor.is_null() {
        // SAFETY: the pointer came from Box::into_raw in this crate and is
        // freed once (the caller's promise).
        let _ = std::panic::catch_unwind(|| drop(unsafe { Box::from_raw(monitor) }));
    }
}

/// Runs `f` on the monitor behind `handle`, recording a failure there.
///
/// # Safety
///
/// `handle` is NULL or a live monitor handle used by no other thread.
unsafe fn with_monitor(
    handle: *mut OodMonitor,
    f: impl FnOnce(&mut Monitor) -> Result<OodMonitorUpdate, Fail>,
    update: *mut OodMonitorUpdate,
) -> OodStatus {
    // SAFETY: the caller promises NULL or a live handle no one else uses.
    let Some(h) = (unsafe { handle.as_mut() }) else {
        return OodStatus::NullArgument;
    };
    let mut message = String::new();
    let status = guard(
        |m| message = m.to_owned(),
        || {
            let u = f(&mut h.monitor)?;
            // SAFETY: the caller promises `update` NULL (refused) or
            // writable.
            unsafe { put(update, u, "update") }
        },
    );
    if status != OodStatus::Ok {
        h.last_error = message;
    }
    status
}

/// One step: the score of the transition executed (NaN or +inf when it
/// could not be scored: it fails closed).
///
/// # Safety
///
/// `monitor` is NULL or a live handle; `update` is NULL or writable.
#[no_mangle]
pub unsafe extern "C" fn ood_monitor_update_score(
    monitor: *mut OodMonitor,
    score: f32,
    update: *mut OodMonitorUpdate,
) -> OodStatus {
    // SAFETY: forwarded from the caller's promise.
    unsafe { with_monitor(monitor, |m| Ok(m.update_score(score).into()), update) }
}

/// One step from the filter's decision: the reference's score when it was
/// kept (`chosen == -1`), else the chosen candidate's (`best_score`).
///
/// # Safety
///
/// `monitor` is NULL or a live handle; `decision` is NULL or points to a
/// decision `ood_filter` wrote; `update` is NULL or writable.
#[no_mangle]
pub unsafe extern "C" fn ood_monitor_update_decision(
    monitor: *mut OodMonitor,
    decision: *const OodDecision,
    update: *mut OodMonitorUpdate,
) -> OodStatus {
    // SAFETY: the caller promises NULL or a valid decision.
    let d = unsafe { decision.as_ref() };
    // SAFETY: forwarded from the caller's promise.
    unsafe {
        with_monitor(
            monitor,
            |m| {
                let d = d.ok_or_else(|| Fail::null("decision"))?;
                let score = if d.chosen < 0 {
                    d.reference_score
                } else {
                    d.best_score
                };
                Ok(m.update_score(score).into())
            },
            update,
        )
    }
}

/// One step from a p-value computed elsewhere (it must be valid).
///
/// # Safety
///
/// `monitor` is NULL or a live handle; `update` is NULL or writable.
#[no_mangle]
pub unsafe extern "C" fn ood_monitor_update_p_value(
    monitor: *mut OodMonitor,
    p_value: f64,
    update: *mut OodMonitorUpdate,
) -> OodStatus {
    // SAFETY: forwarded from the caller's promise.
    unsafe { with_monitor(monitor, |m| Ok(m.update_p_value(p_value)?.into()), update) }
}

/// Starts over: M = 1, no alarm, the online reference back to the
/// calibration scores.
///
/// # Safety
///
/// `monitor` is NULL or a live handle.
#[no_mangle]
pub unsafe extern "C" fn ood_monitor_reset(monitor: *mut OodMonitor) -> OodStatus {
    // SAFETY: the caller promises NULL or a live handle.
    let Some(h) = (unsafe { monitor.as_mut() }) else {
        return OodStatus::NullArgument;
    };
    guard(
        |_| {},
        || {
            h.monitor.reset();
            Ok(())
        },
    )
}

/// Sets `*len` to the JSON's length and copies it, NUL-terminated, into
/// `buf` when `cap` holds it and the NUL (else `BUFFER_TOO_SMALL`).
///
/// # Safety
///
/// `buf` is NULL or holds `cap` writable bytes; `len` is NULL or writable.
unsafe fn json_out(json: &str, buf: *mut c_char, cap: usize, len: *mut usize) -> Result<(), Fail> {
    // SAFETY: the caller promises `len` NULL (refused) or writable.
    unsafe { put(len, json.len(), "len")? };
    if buf.is_null() || cap <= json.len() {
        return Err(Fail::buffer("buf", json.len() + 1, cap));
    }
    // SAFETY: `buf` is non-NULL with `cap > json.len()` writable bytes
    // (checked above, the caller's promise).
    unsafe { write_message(json, buf, cap) };
    Ok(())
}

/// The monitor's whole state as JSON, to save across a reboot: up to `cap`
/// bytes with a NUL go to `buf`, and `*len` is set to the JSON's length
/// without the NUL (call with `cap` 0 to size the buffer:
/// `BUFFER_TOO_SMALL`).
///
/// # Safety
///
/// `monitor` is NULL or a live handle; `buf` is NULL or holds `cap`
/// writable bytes; `len` is NULL or writable.
#[no_mangle]
pub unsafe extern "C" fn ood_monitor_save(
    monitor: *const OodMonitor,
    buf: *mut c_char,
    cap: usize,
    len: *mut usize,
) -> OodStatus {
    // SAFETY: the caller promises NULL or a live handle.
    let Some(h) = (unsafe { monitor.as_ref() }) else {
        return OodStatus::NullArgument;
    };
    guard(
        |_| {},
        || {
            // SAFETY: forwarded from the caller's promise.
            unsafe { json_out(&h.monitor.state().to_json(), buf, cap, len) }
        },
    )
}

/// A monitor restored from JSON `ood_monitor_save` wrote (`json_len`
/// bytes), over `filter`'s calibration scores; refused for another
/// detector's.
///
/// # Safety
///
/// `filter` is NULL or a live handle; `json` is NULL or holds `json_len`
/// readable bytes; `out` is NULL or writable.
#[no_mangle]
pub unsafe extern "C" fn ood_monitor_restore(
    filter: *const OodFilter,
    json: *const c_char,
    json_len: usize,
    out: *mut *mut OodMonitor,
) -> OodStatus {
    // SAFETY: forwarded from the caller's promise.
    unsafe {
        crate::filter::with_filter(filter, |h| {
            // SAFETY: the caller promises `json_len` readable bytes.
            let bytes = slice(json.cast::<u8>(), json_len, "json")?;
            let text = std::str::from_utf8(bytes)
                .map_err(|_| Fail::new(OodStatus::Usage, "`json` is not UTF-8"))?;
            let state = MonitorState::from_json(text)?;
            let monitor = h.filter.restore_monitor(state)?;
            let handle = Box::new(OodMonitor {
                monitor,
                last_error: String::new(),
            });
            // SAFETY: the caller promises `out` NULL (refused) or writable.
            put(out, Box::into_raw(handle), "out")
        })
    }
}

/// Copies the monitor's last failure message into `buf` (`len` bytes,
/// truncated, NUL-terminated); returns the message's full length.
///
/// # Safety
///
/// `monitor` is NULL or a live handle; `buf` is NULL or holds `len`
/// writable bytes.
#[no_mangle]
pub unsafe extern "C" fn ood_monitor_last_error(
    monitor: *const OodMonitor,
    buf: *mut c_char,
    len: usize,
) -> usize {
    // SAFETY: the caller promises NULL or a live handle, and `len` bytes
    // at a non-NULL `buf`.
    unsafe {
        match monitor.as_ref() {
            Some(m) => write_message(&m.last_error, buf, len),
            None => write_message("the monitor handle is NULL", buf, len),
        }
    }
}

/// The state of the filter's own monitor (`OodOpenOptions.monitor`) as
/// JSON, as `ood_monitor_save` writes a monitor's; `USAGE` when the filter
/// owns none.
///
/// # Safety
///
/// `filter` is NULL or a live handle; `buf` is NULL or holds `cap`
/// writable bytes; `len` is NULL or writable.
#[no_mangle]
pub unsafe extern "C" fn ood_filter_monitor_save(
    filter: *const OodFilter,
    buf: *mut c_char,
    cap: usize,
    len: *mut usize,
) -> OodStatus {
    let call = |h: &OodFilter| {
        let Some(state) = h.filter.own_monitor_state() else {
            return Err(Fail::new(
                OodStatus::Usage,
                "the filter owns no monitor (OodOpenOptions.monitor was NULL)",
            ));
        };
        // SAFETY: forwarded from the caller's promise.
        unsafe { json_out(&state.to_json(), buf, cap, len) }
    };
    // SAFETY: the caller promises NULL or a live handle.
    unsafe { crate::filter::with_filter(filter, call) }
}

/// Restores the filter's own monitor from JSON `ood_filter_monitor_save`
/// wrote (`json_len` bytes), after a reboot.
///
/// # Safety
///
/// `filter` is NULL or a live handle; `json` is NULL or holds `json_len`
/// readable bytes.
#[no_mangle]
pub unsafe extern "C" fn ood_filter_monitor_restore(
    filter: *const OodFilter,
    json: *const c_char,
    json_len: usize,
) -> OodStatus {
    let call = |h: &OodFilter| {
        // SAFETY: the caller promises `json_len` readable bytes.
        let bytes = unsafe { slice(json.cast::<u8>(), json_len, "json")? };
        let text = std::str::from_utf8(bytes)
            .map_err(|_| Fail::new(OodStatus::Usage, "`json` is not UTF-8"))?;
        h.filter
            .restore_own_monitor(MonitorState::from_json(text)?)
            .map_err(Fail::from)
    };
    // SAFETY: the caller promises NULL or a live handle.
    unsafe { crate::filter::with_filter(filter, call) }
}

/// Starts the filter's own monitor over (nothing without one).
///
/// # Safety
///
/// `filter` is NULL or a live handle.
#[no_mangle]
pub unsafe extern "C" fn ood_filter_monitor_reset(filter: *const OodFilter) -> OodStatus {
    let call = |h: &OodFilter| {
        h.filter.reset_own_monitor();
        Ok(())
    };
    // SAFETY: the caller promises NULL or a live handle.
    unsafe { crate::filter::with_filter(filter, call) }
}
