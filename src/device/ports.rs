//! Serial port listing for the operator (docs/DESIGN.md).

use serialport::SerialPortType;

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
