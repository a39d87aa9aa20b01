//! `fes-ilc emulate --protocol sciencemode2|sciencemode4`: a RehaStim2 or RehaMove3
//! with a simulated subject on a pty, the goniometer on a second pty.
//!
//! stdout: line 1 the device's pty, line 2 the goniometer's. `--status-file` is
//! rewritten atomically on every change with an [`EmuStatus::line`]; stderr gets the
//! same line prefixed `emulate:` unless `--quiet`. Exits when the host closes the
//! device port after connecting, or on SIGTERM/SIGINT/SIGHUP (output off first).

use std::io::Write;
use std::sync::Arc;
use std::time::Duration;

use crate::device::emulator::EmulatorPty;
use crate::device::sciencemode::emu::{Control, EmuStatus, EmulatedRig, Injection, serve};
use crate::device::sciencemode::sm2_emulator::Sm2Device;
use crate::device::sciencemode::sm4_emulator::Sm4Device;
use crate::headless::emulate::EmulateArgs;

/// Parse `KIND@SECONDS`.
pub fn parse_inject(s: &str) -> Result<(Injection, Duration), String> {
    let (kind, at) = s
        .split_once('@')
        .ok_or_else(|| format!("--inject '{s}': expected KIND@SECONDS, e.g. electrode@3"))?;
    let secs: f64 = at
        .parse()
        .ok()
        .filter(|v: &f64| v.is_finite() && *v >= 0.0)
        .ok_or_else(|| format!("--inject '{s}': bad seconds '{at}'"))?;
    Ok((kind.parse()?, Duration::from_secs_f64(secs)))
}

pub fn run(args: &EmulateArgs) -> anyhow::Result<()> {
    let core: Box<dyn crate::device::sciencemode::emu::DeviceCore> = match args.protocol.as_str() {
        "sciencemode2" => {
            Box::new(Sm2Device::new().with_latency(Duration::from_millis(args.latency_ms)))
        }
        _ => Box::new(Sm4Device::new()),
    };
    let mut rig = EmulatedRig::new(core, &args.subject, args.seed).map_err(anyhow::Error::msg)?;
    if let Some(spec) = &args.inject {
        let (what, after) = parse_inject(spec).map_err(anyhow::Error::msg)?;
        rig.schedule(what, after);
    }
    let control = Arc::new(Control::default());
    for sig in [
        signal_hook::consts::SIGTERM,
        signal_hook::consts::SIGINT,
        signal_hook::consts::SIGHUP,
    ] {
        // SAFETY: the handler only stores an atomic flag (async-signal-safe).
        let c = control.clone();
        unsafe {
            signal_hook::low_level::register(sig, move || {
                c.stop.store(true, std::sync::atomic::Ordering::SeqCst)
            })
        }
        .map_err(|e| anyhow::anyhow!("cannot install signal handler: {e}"))?;
    }
    let stim = EmulatorPty::open().map_err(|e| anyhow::anyhow!("cannot open a pty: {e}"))?;
    let angle = EmulatorPty::open().map_err(|e| anyhow::anyhow!("cannot open a pty: {e}"))?;
    {
        let mut out = std::io::stdout().lock();
        writeln!(out, "{}", stim.path)?;
        writeln!(out, "{}", angle.path)?;
        out.flush()?;
    }
    let mut status_err = None;
    let exit = serve(&mut rig, stim, angle, &control, |st: &EmuStatus| {
        if let Some(p) = &args.status_file {
            let tmp = p.with_extension("tmp");
            let r = std::fs::write(&tmp, format!("{}\n", st.line()))
                .and_then(|_| std::fs::rename(&tmp, p));
            if let Err(e) = r
                && status_err.is_none()
            {
                status_err = Some(format!("cannot write status file {}: {e}", p.display()));
            }
        }
        if !args.quiet {
            eprintln!("emulate: {}", st.line());
        }
    })
    .map_err(|e| anyhow::anyhow!("emulator I/O: {e}"))?;
    if let Some(e) = status_err {
        anyhow::bail!(e);
    }
    if !args.quiet {
        eprintln!("emulate: exit ({exit:?})");
    }
    Ok(())
}
