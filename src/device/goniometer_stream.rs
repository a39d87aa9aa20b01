//! A goniometer on its own serial link (docs/FORMATS.md): text lines `t_ms,angle_deg`
//! (e.g. a Bluetooth serial module). Spec: `serial:PATH[,BAUD]` (default 115200).
//!
//! Malformed lines are counted and skipped; over-long lines (> [`MAX_LINE`] bytes) are
//! discarded up to the next newline, so the buffer stays bounded. Lines that keep
//! arriving unusable ([`UNUSABLE_LINES_STOP`] in a row, no sample since) are an error
//! that says what was wrong with them, not a silent sensor. [`StreamStats`]
//! gives the supervisor the sample rate and the longest gap between arrivals.

use std::collections::VecDeque;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use serialport::SerialPort;

use super::ports::{PortSettings, ReadEvent, ReaderThread, open_port};
use super::{AngleSample, AngleSensor, DeviceError, DeviceFault};

/// Longest accepted line (bytes, without the newline).
pub const MAX_LINE: usize = 128;

/// This many unusable lines in a row (30 ms at 100 Hz, within the 50 ms silence limit)
/// with no sample since make [`AngleSensor::drain`] fail with their reason.
pub const UNUSABLE_LINES_STOP: u64 = 3;

/// Parse `serial:PATH[,BAUD]` into (path, baud).
pub fn parse_spec(spec: &str) -> Result<(String, u32), String> {
    let a: super::AngleSpec = spec.parse()?;
    a.serial()
        .map(|(path, baud)| (path.to_string(), baud))
        .ok_or_else(|| format!("angle sensor spec '{spec}' must look like serial:PATH[,BAUD]"))
}

/// Parse one line `t_ms,angle_deg` (whitespace around fields allowed).
pub fn parse_line(line: &str) -> Option<AngleSample> {
    check_line(line).ok()
}

/// [`parse_line`], saying what is wrong with a line that is not a sample.
pub fn check_line(line: &str) -> Result<AngleSample, String> {
    let shown: String = line.trim().chars().take(40).collect();
    let (t, a) = line
        .trim()
        .split_once(',')
        .ok_or_else(|| format!("'{shown}' is not `t_ms,angle_deg`"))?;
    let t_ms: f64 = t
        .trim()
        .parse()
        .map_err(|_| format!("time '{}' is not a number", t.trim()))?;
    let deg: f64 = a
        .trim()
        .parse()
        .map_err(|_| format!("angle '{}' is not a number", a.trim()))?;
    if !t_ms.is_finite() || t_ms < 0.0 {
        return Err(format!("time '{}' is not a finite time ≥ 0", t.trim()));
    }
    if !deg.is_finite() {
        return Err(format!("angle '{}' is not a finite number", a.trim()));
    }
    if deg.abs() > 360.0 {
        return Err(format!("angle {deg}° is beyond ±360°"));
    }
    Ok(AngleSample {
        t_s: t_ms / 1000.0,
        angle_rad: deg.to_radians(),
    })
}

/// Sample-rate and gap statistics.
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize)]
pub struct StreamStats {
    pub samples: u64,
    pub malformed_lines: u64,
    /// Samples received in the last second (host clock).
    pub samples_per_s: f64,
    /// Longest time between two consecutive samples' arrival (host clock), ms.
    pub longest_gap_ms: f64,
    /// Time since the last sample arrived, ms (`None` before the first).
    pub since_last_ms: Option<f64>,
    pub dropped_samples: u64,
}

/// Line splitter + parser + statistics, with no I/O (fed by the reader thread).
#[derive(Debug)]
pub struct LineParser {
    line: Vec<u8>,
    overlong: bool,
    samples: VecDeque<AngleSample>,
    arrivals: VecDeque<Instant>,
    last_arrival: Option<Instant>,
    max_buffered: usize,
    stats: StreamStats,
    /// Unusable lines since the last sample, and what was wrong with the last one.
    unusable_in_a_row: u64,
    last_unusable: Option<String>,
}

impl Default for LineParser {
    fn default() -> Self {
        Self::new(10_000)
    }
}

impl LineParser {
    pub fn new(max_buffered: usize) -> Self {
        Self {
            line: Vec::with_capacity(MAX_LINE),
            overlong: false,
            samples: VecDeque::new(),
            arrivals: VecDeque::new(),
            last_arrival: None,
            max_buffered: max_buffered.max(1),
            stats: StreamStats::default(),
            unusable_in_a_row: 0,
            last_unusable: None,
        }
    }

    /// Feed raw bytes that arrived at `now`.
    pub fn push(&mut self, bytes: &[u8], now: Instant) {
        for &b in bytes {
            match b {
                b'\n' | b'\r' => {
                    if self.overlong {
                        self.unusable(format!("a line longer than {MAX_LINE} bytes"));
                        self.overlong = false;
                    } else if !self.line.is_empty() {
                        let parsed = std::str::from_utf8(&self.line)
                            .map_err(|_| "a line that is not text".to_string())
                            .and_then(check_line);
                        match parsed {
                            Ok(s) => self.accept(s, now),
                            Err(why) => self.unusable(why),
                        }
                    }
                    self.line.clear();
                }
                _ if self.overlong => {}
                _ if self.line.len() >= MAX_LINE => {
                    self.overlong = true;
                    self.line.clear();
                }
                _ => self.line.push(b),
            }
        }
    }

    fn unusable(&mut self, why: String) {
        self.stats.malformed_lines += 1;
        self.unusable_in_a_row += 1;
        self.last_unusable = Some(why);
    }

    /// Unusable lines since the last sample and what was wrong with the last, once
    /// there were at least [`UNUSABLE_LINES_STOP`].
    pub fn unusable_run(&self) -> Option<(u64, &str)> {
        (self.unusable_in_a_row >= UNUSABLE_LINES_STOP).then(|| {
            (
                self.unusable_in_a_row,
                self.last_unusable.as_deref().unwrap_or(""),
            )
        })
    }

    fn accept(&mut self, s: AngleSample, now: Instant) {
        self.unusable_in_a_row = 0;
        self.stats.samples += 1;
        if let Some(prev) = self.last_arrival {
            let gap = now.duration_since(prev).as_secs_f64() * 1000.0;
            if gap > self.stats.longest_gap_ms {
                self.stats.longest_gap_ms = gap;
            }
        }
        self.last_arrival = Some(now);
        self.arrivals.push_back(now);
        while self
            .arrivals
            .front()
            .is_some_and(|t| now.duration_since(*t) > Duration::from_secs(1))
        {
            self.arrivals.pop_front();
        }
        if self.samples.len() >= self.max_buffered {
            self.samples.pop_front();
            self.stats.dropped_samples += 1;
        }
        self.samples.push_back(s);
    }

    pub fn drain(&mut self) -> Vec<AngleSample> {
        self.samples.drain(..).collect()
    }

    pub fn stats(&self, now: Instant) -> StreamStats {
        let mut s = self.stats.clone();
        let recent = self
            .arrivals
            .iter()
            .filter(|t| now.duration_since(**t) <= Duration::from_secs(1))
            .count();
        s.samples_per_s = recent as f64;
        s.since_last_ms = self
            .last_arrival
            .map(|t| now.duration_since(t).as_secs_f64() * 1000.0);
        s
    }
}

struct Inner {
    parser: Mutex<LineParser>,
    disconnected: Mutex<Option<String>>,
}

/// A `t_ms,angle_deg` line stream on a serial port, as an [`AngleSensor`].
pub struct GoniometerStream {
    name: String,
    inner: Arc<Inner>,
    _reader: ReaderThread,
}

impl GoniometerStream {
    /// Open from a spec `serial:PATH[,BAUD]`.
    pub fn open_spec(spec: &str) -> Result<Self, DeviceError> {
        let (path, baud) = parse_spec(spec).map_err(DeviceError::Protocol)?;
        Self::open(&path, baud)
    }

    pub fn open(path: &str, baud: u32) -> Result<Self, DeviceError> {
        let port = open_port(
            path,
            &PortSettings::eight_n_one(baud, Duration::from_millis(20)),
        )?;
        Self::from_port(port, format!("serial:{path},{baud}"))
    }

    pub fn from_port(
        port: Box<dyn SerialPort>,
        name: impl Into<String>,
    ) -> Result<Self, DeviceError> {
        let name = name.into();
        let inner = Arc::new(Inner {
            parser: Mutex::new(LineParser::default()),
            disconnected: Mutex::new(None),
        });
        let i2 = inner.clone();
        let reader = ReaderThread::spawn("goniometer", port, name.clone(), move |ev| match ev {
            ReadEvent::Bytes(b) => {
                let now = Instant::now();
                let mut p = i2.parser.lock().unwrap_or_else(|p| p.into_inner());
                p.push(b, now);
            }
            ReadEvent::Quiet => {}
            ReadEvent::Hangup(why) => set_disc(&i2, why),
        })?;
        Ok(Self {
            name,
            inner,
            _reader: reader,
        })
    }

    /// Rate and gap statistics now.
    pub fn stats(&self) -> StreamStats {
        self.inner
            .parser
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .stats(Instant::now())
    }
}

fn set_disc(i: &Inner, why: String) {
    let mut d = i.disconnected.lock().unwrap_or_else(|p| p.into_inner());
    if d.is_none() {
        *d = Some(why);
    }
}

impl AngleSensor for GoniometerStream {
    fn drain(&mut self) -> Result<Vec<AngleSample>, DeviceError> {
        let mut p = self.inner.parser.lock().unwrap_or_else(|p| p.into_inner());
        let v = p.drain();
        if v.is_empty()
            && let Some((n, why)) = p.unusable_run()
        {
            return Err(DeviceError::Protocol(format!(
                "{}: {n} unusable goniometer lines in a row and no sample since (last: {why})",
                self.name
            )));
        }
        drop(p);
        if v.is_empty()
            && let Some(why) = self
                .inner
                .disconnected
                .lock()
                .unwrap_or_else(|p| p.into_inner())
                .clone()
        {
            return Err(DeviceError::Fault(DeviceFault::Disconnected(why)));
        }
        Ok(v)
    }

    fn describe(&self) -> String {
        self.name.clone()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn lines_and_stats() {
        let mut p = LineParser::default();
        let t0 = Instant::now();
        p.push(b"0,10.0\n10,1", t0);
        p.push(
            b"1.5\r\ngarbage\n20,abc\n\n",
            t0 + Duration::from_millis(10),
        );
        let long = vec![b'1'; 500];
        p.push(&long, t0 + Duration::from_millis(40));
        p.push(b"\n30,12\n", t0 + Duration::from_millis(40));
        let s = p.drain();
        assert_eq!(s.len(), 3);
        assert!((s[1].angle_rad - 11.5f64.to_radians()).abs() < 1e-12);
        let st = p.stats(t0 + Duration::from_millis(50));
        assert_eq!(st.samples, 3);
        assert_eq!(st.malformed_lines, 3);
        assert!((st.longest_gap_ms - 30.0).abs() < 1e-6);
        assert_eq!(st.samples_per_s, 3.0);
    }

    #[test]
    fn unusable_lines_in_a_row_say_what_was_wrong() {
        let mut p = LineParser::default();
        let t0 = Instant::now();
        p.push(b"0,10.0\ngarbage\n10,nan\n", t0);
        assert!(p.unusable_run().is_none(), "two are not yet a run");
        p.push(b"20,NaN\n", t0);
        assert_eq!(
            p.unusable_run(),
            Some((3, "angle 'NaN' is not a finite number"))
        );
        p.push(b"30,1.0\n", t0);
        assert!(p.unusable_run().is_none(), "a sample ends the run");
        p.push(&[b'7'; 300], t0);
        p.push(b"\n\xff\xfe\n,\n", t0);
        let (n, why) = p.unusable_run().unwrap();
        assert_eq!(n, 3);
        assert!(
            why.contains("not `t_ms,angle_deg`") || why.contains("not a number"),
            "{why}"
        );
        let mut q = LineParser::default();
        q.push(&[b'7'; 300], t0);
        q.push(b"\n", t0);
        q.push(&[b'7'; 300], t0);
        q.push(b"\n", t0);
        q.push(&[b'7'; 300], t0);
        q.push(b"\n", t0);
        assert_eq!(q.unusable_run(), Some((3, "a line longer than 128 bytes")));
    }

    #[test]
    fn specs() {
        assert_eq!(
            parse_spec("serial:/dev/rfcomm0").unwrap(),
            ("/dev/rfcomm0".into(), 115200)
        );
        assert_eq!(
            parse_spec("serial:/dev/x,9600").unwrap(),
            ("/dev/x".into(), 9600)
        );
        assert!(parse_spec("serial:/dev/x,fast").is_err());
        assert!(parse_spec("bt:/dev/x").is_err());
    }
}
