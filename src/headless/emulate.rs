//! `fes-ilc emulate`: an FSP/1 stimulator + goniometer on a pseudo-terminal, or (with
//! `--protocol sciencemode2|sciencemode4`) a RehaStim2 / RehaMove3 and a goniometer stream.
//!
//! * stdout, first line: the slave path to open (`serial:PATH`), flushed at once.
//! * `--status-file PATH`: rewritten atomically (temp file + rename) whenever the applied
//!   pulse width, state, fault count or connection change, as one line
//!   `applied_pw_us=N state=idle|armed|faulted max_pw_us=N watchdog_ms=N t_ms=N frames=N
//!   bad_frames=N faults_sent=N last_fault=NAME connected=0|1 running=0|1`.
//! * stderr: the same line, prefixed `emulate:`, on every change (human log).
//! * Exits 0 when the host closes the port after having connected, or on
//!   SIGTERM/SIGINT/SIGHUP; output is zeroed first and a final status with `running=0`
//!   written.

use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::AtomicBool;

use std::time::Duration;

use crate::device::emulator::{
    EmulatedDevice, EmulatorConfig, EmulatorCore, EmulatorPty, EmulatorStatus, serve,
};
use crate::device::sciencemode::emu::{DeviceCore, EmuStatus, EmulatedRig, Injection};
use crate::device::sciencemode::sm2_emulator::Sm2Device;
use crate::device::sciencemode::sm4_emulator::Sm4Device;

/// What `fes-ilc emulate` emulates.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum EmulatedProtocol {
    /// The fes-ilc board (FSP/1) with its goniometer.
    Fsp1,
    /// A RehaStim2 (ScienceMode 2) and a goniometer stream.
    Sciencemode2,
    /// A RehaMove3 (ScienceMode 4) and a goniometer stream.
    Sciencemode4,
}

/// Arguments of `fes-ilc emulate`.
#[derive(Debug, Clone, clap::Args)]
pub struct EmulateArgs {
    /// Simulated subject behind the board: a built-in name or a subject TOML file.
    #[arg(long, default_value = crate::plant::DEFAULT_SUBJECT)]
    pub subject: String,
    /// Seed of the simulated subject's noise.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// The board's watchdog limit and default (ms); an ARM asking for more gets this.
    #[arg(long, default_value_t = 100, value_parser = clap::value_parser!(u16).range(1..))]
    pub watchdog_ms: u16,
    /// The board's hard pulse-width limit (µs).
    #[arg(long, default_value_t = 1000)]
    pub hard_max_us: u16,
    /// File rewritten with the applied pulse width and state on every change.
    #[arg(long)]
    pub status_file: Option<PathBuf>,
    /// Do not send ANGLE frames (a board without a goniometer).
    #[arg(long)]
    pub no_angle: bool,
    /// Quiet: no status lines on stderr.
    #[arg(long, short)]
    pub quiet: bool,
    /// Serve on after the host closes the port, like a device that stays plugged in
    /// and switched on: a host that reconnects (the TUI switching profiles back, a
    /// second program after a first one exited) finds it again, in the state it was
    /// left in.
    #[arg(long)]
    pub stay_plugged: bool,
    /// The device emulated. The ScienceMode devices print a second line, the goniometer
    /// stream's pty (`t_ms,angle_deg` lines, for `--angle serial:PATH`).
    #[arg(long, value_enum, default_value_t = EmulatedProtocol::Fsp1)]
    pub protocol: EmulatedProtocol,
    /// ScienceMode devices: raise a device error once stimulation has run S seconds,
    /// `KIND@S` with KIND kill-switch, electrode, module, timeout, low-current or mute.
    #[arg(long)]
    pub inject: Option<String>,
    /// ScienceMode 2: reply latency of the emulated RehaStim2 (ms; the device's 10–24).
    #[arg(long, default_value_t = 10)]
    pub latency_ms: u64,
}

fn write_status(path: &Path, line: &str) -> std::io::Result<()> {
    let tmp = path.with_extension("tmp");
    std::fs::write(&tmp, format!("{line}\n"))?;
    std::fs::rename(&tmp, path)
}

/// One status change, for either emulator: the status file (the first write error is
/// kept for the exit) and, unless `--quiet`, stderr.
fn report_status(args: &EmulateArgs, line: &str, status_err: &mut Option<String>) {
    if let Some(p) = &args.status_file
        && let Err(e) = write_status(p, line)
        && status_err.is_none()
    {
        *status_err = Some(format!("cannot write status file {}: {e}", p.display()));
    }
    if !args.quiet {
        eprintln!("emulate: {line}");
    }
}

pub fn run(args: EmulateArgs) -> anyhow::Result<()> {
    match args.protocol {
        EmulatedProtocol::Fsp1 => {
            let config = EmulatorConfig {
                watchdog_ms: args.watchdog_ms,
                hard_max_pw_us: args.hard_max_us,
                angle_period_ms: if args.no_angle { 0 } else { 10 },
                ..EmulatorConfig::default()
            };
            let core = EmulatorCore::with_subject(&args.subject, args.seed, config)
                .map_err(anyhow::Error::msg)?;
            serve_until_done(&args, core, false, |st: &EmulatorStatus| st.line())
        }
        EmulatedProtocol::Sciencemode2 | EmulatedProtocol::Sciencemode4 => {
            let core: Box<dyn DeviceCore> = if args.protocol == EmulatedProtocol::Sciencemode2 {
                Box::new(Sm2Device::new().with_latency(Duration::from_millis(args.latency_ms)))
            } else {
                Box::new(Sm4Device::new())
            };
            let mut rig =
                EmulatedRig::new(core, &args.subject, args.seed).map_err(anyhow::Error::msg)?;
            if let Some(spec) = &args.inject {
                let (what, after) = parse_inject(spec).map_err(anyhow::Error::msg)?;
                rig.schedule(what, after);
            }
            serve_until_done(&args, rig, true, |st: &EmuStatus| st.line())
        }
    }
}

/// Serve `device` on a pty (and, with `side`, its goniometer stream on a second one)
/// until the host closes the port or a SIGTERM/SIGINT/SIGHUP: stdout gets the pty paths,
/// every status change goes to the status file and stderr.
fn serve_until_done<D: EmulatedDevice>(
    args: &EmulateArgs,
    mut device: D,
    side: bool,
    line: impl Fn(&D::Status) -> String,
) -> anyhow::Result<()> {
    let stop = Arc::new(AtomicBool::new(false));
    for sig in [
        signal_hook::consts::SIGTERM,
        signal_hook::consts::SIGINT,
        signal_hook::consts::SIGHUP,
    ] {
        signal_hook::flag::register(sig, stop.clone())
            .map_err(|e| anyhow::anyhow!("cannot install signal handler: {e}"))?;
    }
    let open = || EmulatorPty::open().map_err(|e| anyhow::anyhow!("cannot open a pty: {e}"));
    let mut pty = open()?;
    pty.stay_plugged = args.stay_plugged;
    let side = if side { Some(open()?) } else { None };
    {
        let mut out = std::io::stdout().lock();
        writeln!(out, "{}", pty.path)?;
        if let Some(s) = &side {
            writeln!(out, "{}", s.path)?;
        }
        out.flush()?;
    }
    let mut status_err = None;
    let exit = serve(&mut device, pty, side, &stop, |st| {
        report_status(args, &line(st), &mut status_err)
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
