//! Serial ports: the listing for the operator (docs/DESIGN.md), the one place a
//! device's port is opened and set up ([`open_port`], [`PortSettings`]), and the one
//! reader thread every serial link runs ([`ReaderThread`]).

use std::io::{self, Read};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::thread::JoinHandle;
use std::time::Duration;

use serialport::{SerialPort, SerialPortType};

use super::DeviceError;

/// One serial port.
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize)]
pub struct PortEntry {
    pub name: String,
    /// "usb", "pci", "bluetooth" or "unknown".
    pub kind: String,
    /// USB vendor/product/serial where known.
    pub detail: Option<String>,
}

/// The serial ports the OS reports.
pub fn list() -> Result<Vec<PortEntry>, serialport::Error> {
    let mut v: Vec<PortEntry> = serialport::available_ports()?
        .into_iter()
        .map(|p| {
            let (kind, detail) = match p.port_type {
                SerialPortType::UsbPort(u) => {
                    let mut d = format!("{:04x}:{:04x}", u.vid, u.pid);
                    for s in [u.manufacturer, u.product, u.serial_number]
                        .into_iter()
                        .flatten()
                    {
                        d.push(' ');
                        d.push_str(&s);
                    }
                    ("usb", Some(d))
                }
                SerialPortType::PciPort => ("pci", None),
                SerialPortType::BluetoothPort => ("bluetooth", None),
                SerialPortType::Unknown => ("unknown", None),
            };
            PortEntry {
                name: p.port_name,
                kind: kind.to_string(),
                detail,
            }
        })
        .collect();
    v.sort_by(|a, b| a.name.cmp(&b.name));
    Ok(v)
}

/// The `--device` spellings for a port: the FSP/1 board, a RehaStim2, a RehaMove3/P24.
pub fn device_specs(port: &str) -> [String; 3] {
    [
        format!("serial:{port}"),
        format!("rehastim2:{port}"),
        format!("rehamove:{port}"),
    ]
}

/// How a device's serial port is set up: 8 data bits and these.
#[derive(Debug, Clone, Copy)]
pub struct PortSettings {
    pub baud: u32,
    pub parity: serialport::Parity,
    pub stop_bits: serialport::StopBits,
    pub flow_control: serialport::FlowControl,
    /// Longest a single frame write may block.
    pub write_timeout: Duration,
}

impl PortSettings {
    /// 8N1, no flow control (the FSP/1 board, a goniometer stream).
    pub fn eight_n_one(baud: u32, write_timeout: Duration) -> Self {
        Self {
            baud,
            parity: serialport::Parity::None,
            stop_bits: serialport::StopBits::One,
            flow_control: serialport::FlowControl::None,
            write_timeout,
        }
    }
}

/// Open `path` with `settings`, close-on-exec (a child process must not keep the
/// device open).
pub fn open_port(path: &str, settings: &PortSettings) -> Result<Box<dyn SerialPort>, DeviceError> {
    let builder = serialport::new(path, settings.baud)
        .data_bits(serialport::DataBits::Eight)
        .parity(settings.parity)
        .stop_bits(settings.stop_bits)
        .flow_control(settings.flow_control)
        .timeout(settings.write_timeout);
    let open_err = |e: serialport::Error| {
        DeviceError::Io(io::Error::other(format!(
            "cannot open serial port {path}: {e}"
        )))
    };
    #[cfg(unix)]
    {
        use std::os::fd::AsRawFd;
        let port = builder.open_native().map_err(open_err)?;
        super::emulator::set_cloexec(port.as_raw_fd());
        Ok(Box::new(port))
    }
    #[cfg(not(unix))]
    {
        builder.open().map_err(open_err)
    }
}

/// An open serial port.
pub type Port = Box<dyn SerialPort>;

/// Split an open port into its write side (writes bounded by `write_timeout`) and a
/// clone for a [`ReaderThread`]; input queued before now is discarded.
pub fn split_port(
    mut port: Box<dyn SerialPort>,
    write_timeout: Duration,
) -> Result<(Port, Port), DeviceError> {
    let _ = port.clear(serialport::ClearBuffer::Input);
    let reader = port.try_clone().map_err(to_io)?;
    port.set_timeout(write_timeout).map_err(to_io)?;
    Ok((port, reader))
}

fn to_io(e: serialport::Error) -> DeviceError {
    DeviceError::Io(io::Error::other(e))
}

/// What one read of a [`ReaderThread`] brought.
pub enum ReadEvent<'a> {
    Bytes(&'a [u8]),
    /// Nothing within the read timeout (5 ms).
    Quiet,
    /// The port is gone (why, naming the port); the thread ends after this event.
    Hangup(String),
}

/// The one reader thread every serial link uses: it reads `port` in 5 ms slices and
/// hands each read to the link's handler (decoding, ACK tracking, buffering) until the
/// port hangs up or the thread is dropped (which joins it).
pub struct ReaderThread {
    quit: Arc<AtomicBool>,
    thread: Option<JoinHandle<()>>,
}

impl ReaderThread {
    pub fn spawn(
        thread_name: &str,
        mut port: Box<dyn SerialPort>,
        name: String,
        mut handle: impl FnMut(ReadEvent<'_>) + Send + 'static,
    ) -> Result<Self, DeviceError> {
        port.set_timeout(Duration::from_millis(5)).map_err(to_io)?;
        let quit = Arc::new(AtomicBool::new(false));
        let q = quit.clone();
        let thread = std::thread::Builder::new()
            .name(thread_name.into())
            .spawn(move || {
                let mut buf = [0u8; 1024];
                while !q.load(Ordering::SeqCst) {
                    let hangup = match port.read(&mut buf) {
                        Ok(0) => format!("{name}: the device closed the connection (end of file)"),
                        Ok(n) => {
                            handle(ReadEvent::Bytes(&buf[..n]));
                            continue;
                        }
                        Err(e)
                            if matches!(
                                e.kind(),
                                io::ErrorKind::TimedOut
                                    | io::ErrorKind::Interrupted
                                    | io::ErrorKind::WouldBlock
                            ) =>
                        {
                            handle(ReadEvent::Quiet);
                            continue;
                        }
                        Err(e) => format!(
                            "{name}: the device closed the connection or was unplugged ({e})"
                        ),
                    };
                    handle(ReadEvent::Hangup(hangup));
                    return;
                }
            })
            .map_err(DeviceError::Io)?;
        Ok(Self {
            quit,
            thread: Some(thread),
        })
    }
}

impl Drop for ReaderThread {
    fn drop(&mut self) {
        self.quit.store(true, Ordering::SeqCst);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}
