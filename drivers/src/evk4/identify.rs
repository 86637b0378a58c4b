//! What [`Evk4::open`](super::Evk4::open) checks before it writes anything: the Treuzell
//! interface of the USB configuration, the firmware release and the sensor.
//!
//! PID 00f4 is shared by several boards (EVK3 HD with the IMX636, EVK3 with the Gen4.1, older
//! boards on Prophesee's FX3 protocol) and PID 00f5 can carry an IMX646; OpenEB tells them
//! apart by these checks, restated here:
//! - interface: OpenEB `hal_psee_plugins/src/boards/treuzell/tz_libusb_board_command.cpp`,
//!   `TzLibUSBBoardCommand` constructor: the first interface setting of the first configuration
//!   with class 0xFF and the subclass registered for the PID (0x19 for 04b4:00f4 and 04b4:00f5,
//!   `src/plugin/psee_universal.cpp`), protocol 0 (`PSEE_EVK_PROTOCOL`) and three bulk endpoints:
//!   IN (control in), OUT (control out), IN (data);
//! - firmware: the same constructor refuses an EVK3/EVK4 (04b4:00f4/00f5) whose
//!   `TZ_PROP_RELEASE_VERSION` is below 0x30800 ("Firmware of camera ... is no longer
//!   supported");
//! - sensor: OpenEB `src/devices/imx636/imx636_tz_device.cpp`, `TzImx636::can_build`: register
//!   0x14 reads 0xA0401806 and register 0xF128 & 3 is 0 (0b10 is the IMX646:
//!   `imx646_tz_device.cpp`; 0xA0301002/3 is the Gen4.1: `gen41_tz_device.cpp`). OpenEB reads
//!   them before it builds the device, whose constructor runs the init sequence.

/// `bInterfaceClass` of the Treuzell interface (vendor specific).
pub const TREUZELL_CLASS: u8 = 0xFF;
/// `bInterfaceSubClass` of the Treuzell interface on the EVK3/EVK4.
pub const TREUZELL_SUBCLASS: u8 = 0x19;
/// `bInterfaceProtocol` (`PSEE_EVK_PROTOCOL`).
pub const TREUZELL_PROTOCOL: u8 = 0;
/// The oldest EVK3/EVK4 firmware OpenEB accepts (3.8.0).
pub const MIN_FIRMWARE: u32 = 0x0003_0800;
/// Register holding the sensor id.
pub const SENSOR_ID_REGISTER: u32 = 0x0014;
/// The IMX636's sensor id.
pub const IMX636_ID: u32 = 0xA040_1806;
/// Register whose low two bits are the IMX636 / IMX646 variant.
pub const VARIANT_REGISTER: u32 = 0xF128;

/// The Treuzell interface and its endpoints, as the configuration descriptor lists them.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Endpoints {
    /// `bInterfaceNumber`.
    pub interface: u8,
    /// Bulk IN of command answers (the interface's first endpoint).
    pub command_in: u8,
    /// Bulk OUT of commands (the second).
    pub command_out: u8,
    /// Bulk IN of the event data (the third).
    pub data: u8,
}

impl Default for Endpoints {
    /// The EVK4's: interface 0, 0x82, 0x02, 0x81.
    fn default() -> Self {
        Endpoints {
            interface: 0,
            command_in: super::registers::COMMAND_IN,
            command_out: super::registers::COMMAND_OUT,
            data: super::registers::DATA_ENDPOINT,
        }
    }
}

/// One interface setting of a configuration descriptor.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct Setting {
    /// bInterfaceNumber.
    pub number: u8,
    /// bInterfaceClass.
    pub class: u8,
    /// bInterfaceSubClass.
    pub subclass: u8,
    /// bInterfaceProtocol.
    pub protocol: u8,
    /// (bEndpointAddress, bmAttributes) in descriptor order.
    pub endpoints: Vec<(u8, u8)>,
}

/// Why [`treuzell_interface`] found no Treuzell interface.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[non_exhaustive]
pub enum InterfaceSearchError {
    /// A descriptor's length runs past the end, or is below 2.
    #[error("a damaged configuration descriptor (at byte {at})")]
    Damaged {
        /// Byte offset of the bad descriptor.
        at: usize,
    },
    /// The configuration lists no interface.
    #[error("no interface at all")]
    NoInterface,
    /// Interfaces, none of them Treuzell's.
    #[error("{}", .0.iter().map(Setting::describe).collect::<Vec<_>>().join("; "))]
    Others(Vec<Setting>),
}

impl Setting {
    /// `interface N class .. subclass .. protocol .. with K endpoint(s) [..]`.
    #[must_use]
    pub fn describe(&self) -> String {
        let eps: Vec<String> = self
            .endpoints
            .iter()
            .map(|&(a, attr)| {
                let kind = match attr & 3 {
                    0 => "control",
                    1 => "isochronous",
                    2 => "bulk",
                    _ => "interrupt",
                };
                let dir = if a & 0x80 != 0 { "IN" } else { "OUT" };
                format!("{a:#04x} {kind} {dir}")
            })
            .collect();
        format!(
            "interface {} class {:#04x} subclass {:#04x} protocol {:#04x} with {} endpoint(s) [{}]",
            self.number,
            self.class,
            self.subclass,
            self.protocol,
            self.endpoints.len(),
            eps.join(", ")
        )
    }

    fn treuzell(&self) -> Option<Endpoints> {
        let bulk = |i: usize, input: bool| {
            self.endpoints
                .get(i)
                .filter(|&&(a, attr)| attr & 3 == 2 && (a & 0x80 != 0) == input)
                .map(|e| e.0)
        };
        if (self.class, self.subclass, self.protocol)
            != (TREUZELL_CLASS, TREUZELL_SUBCLASS, TREUZELL_PROTOCOL)
            || self.endpoints.len() != 3
        {
            return None;
        }
        Some(Endpoints {
            interface: self.number,
            command_in: bulk(0, true)?,
            command_out: bulk(1, false)?,
            data: bulk(2, true)?,
        })
    }
}

/// Finds the Treuzell interface in a configuration descriptor (with its interface and endpoint
/// descriptors), as OpenEB's `TzLibUSBBoardCommand` does.
///
/// # Errors
/// [`InterfaceSearchError`]: the interfaces found instead, or why the descriptor could not be
/// read.
pub fn treuzell_interface(config: &[u8]) -> Result<Endpoints, InterfaceSearchError> {
    let mut settings: Vec<Setting> = Vec::new();
    let mut at = 0;
    while at + 2 <= config.len() {
        let len = usize::from(config[at]);
        if len < 2 || at + len > config.len() {
            return Err(InterfaceSearchError::Damaged { at });
        }
        let d = &config[at..at + len];
        match d[1] {
            4 if len >= 9 => settings.push(Setting {
                number: d[2],
                class: d[5],
                subclass: d[6],
                protocol: d[7],
                endpoints: Vec::new(),
            }),
            5 if len >= 7 => {
                if let Some(s) = settings.last_mut() {
                    s.endpoints.push((d[2], d[3]));
                }
            }
            _ => {}
        }
        at += len;
    }
    if let Some(e) = settings.iter().find_map(Setting::treuzell) {
        return Ok(e);
    }
    if settings.is_empty() {
        return Err(InterfaceSearchError::NoInterface);
    }
    Err(InterfaceSearchError::Others(settings))
}

/// A release version (`major << 16 | minor << 8 | patch`) as `major.minor.patch`.
#[must_use]
pub fn version(v: u32) -> String {
    format!("{}.{}.{}", (v >> 16) & 0xFF, (v >> 8) & 0xFF, v & 0xFF)
}

/// Whether registers 0x14 and 0xF128 say IMX636; `Err` names what they say instead.
///
/// # Errors
/// What the sensor is.
pub fn check_sensor(id: u32, variant: u32) -> Result<(), &'static str> {
    match (id, variant & 3) {
        (IMX636_ID, 0) => Ok(()),
        (IMX636_ID, 0b10) => Err("an IMX646"),
        (IMX636_ID, _) => Err("an unknown variant of the IMX636's sensor family"),
        (0xA030_1002..=0xA030_1005, _) => Err("a Gen4.1 (an EVK3 Gen4.1 board)"),
        (0x3050_1C01, _) => Err("a GenX320"),
        _ => Err("an unknown sensor"),
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]

    use super::*;

    #[test]
    fn finds_the_treuzell_interface_after_other_descriptors() {
        let mut d = vec![9, 2, 0, 0, 2, 1, 0, 0x80, 0x32];
        // A first interface that is not it, then the Treuzell one with SS companions.
        d.extend_from_slice(&[9, 4, 0, 0, 1, 0xFF, 0x00, 0, 0, 7, 5, 0x81, 2, 0, 4, 0]);
        d.extend_from_slice(&[9, 4, 1, 0, 3, 0xFF, 0x19, 0, 0]);
        for a in [0x83u8, 0x04, 0x85] {
            d.extend_from_slice(&[7, 5, a, 2, 0, 4, 0, 6, 0x30, 15, 0, 0, 0]);
        }
        assert_eq!(
            treuzell_interface(&d),
            Ok(Endpoints {
                interface: 1,
                command_in: 0x83,
                command_out: 0x04,
                data: 0x85
            })
        );
        // Without it: what was found.
        let e = treuzell_interface(&d[..25]).unwrap_err();
        assert!(matches!(&e, InterfaceSearchError::Others(s) if s.len() == 1));
        assert_eq!(
            e.to_string(),
            "interface 0 class 0xff subclass 0x00 protocol 0x00 with 1 endpoint(s) [0x81 bulk IN]"
        );
        assert_eq!(
            treuzell_interface(&[9, 2, 40]),
            Err(InterfaceSearchError::Damaged { at: 0 })
        );
        assert_eq!(
            treuzell_interface(&[9, 2, 9, 0, 0, 1, 0, 0x80, 0x32]),
            Err(InterfaceSearchError::NoInterface)
        );
    }

    #[test]
    fn versions_and_sensors() {
        assert_eq!(version(0x0003_0701), "3.7.1");
        assert!(check_sensor(IMX636_ID, 0).is_ok());
        assert!(check_sensor(IMX636_ID, 2).unwrap_err().contains("IMX646"));
        assert!(check_sensor(0xA030_1003, 0).unwrap_err().contains("Gen4.1"));
    }
}
