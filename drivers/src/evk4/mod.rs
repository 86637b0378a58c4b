//! Prophesee EVK4 (IMX636) driver over any [`Transport`], and its emulator.
//!
//! Commands travel over the bulk command endpoints ([`registers::COMMAND_OUT`] /
//! [`registers::COMMAND_IN`]) as Treuzell frames: `u32 property` (LE), `u32 payload length`,
//! payload. The device answers each frame with one frame of the same property (plus
//! [`tz::FAILURE_FLAG`] on failure). Register access is property [`tz::DEVICE_REG32`] (with
//! [`tz::WRITE_FLAG`] to write). The EVT 3.0 data comes on [`registers::DATA_ENDPOINT`] and is
//! decoded by `panoptes-codec` (this module does no event decoding of its own).
//!
//! Life cycle, OpenEB's (`TzImx636`, `tz_issd_device.cpp`) with neuromorphic-drivers' extras:
//! [`Evk4::open`] identifies the board before writing anything ([`identify`]: the Treuzell
//! interface of the USB configuration, release version and build date (a firmware older than
//! 3.8.0 is refused), serial, device name, compatible strings, then the sensor id registers
//! 0x14 and 0xF128: only the IMX636 is accepted); [`Evk4::configure`] runs `stop`, `destroy`,
//! `init`, the post-init steps ([`registers::POST_INIT`]: temperature ADC, IPH mirror, LIFO),
//! puts the event filters in bypass ([`registers::FILTERS_BYPASS`]), reads the factory biases
//! (after init's reset pulse, as OpenEB's `Imx636_LL_Biases` does), then writes biases, ROI
//! (the whole sensor when none is set), ERC and the trigger input, with the pixels held in
//! reset; [`Evk4::start`] drains what the board still holds on the data endpoint, starts the
//! bulk stream, then runs `start` (which releases the pixels); [`Evk4::stop`] runs `stop`,
//! then ends the stream. [`Evk4::update`] writes only the registers whose settings changed.

pub mod bias_file;
#[cfg(feature = "emulators")]
mod emu_features;
#[cfg(feature = "emulators")]
pub mod emulator;
pub mod features;
pub mod identify;
pub mod registers;
#[cfg(feature = "emulators")]
pub mod sync;

use std::time::Duration;

use panoptes_usb::{
    BulkStream, DeviceFilter, DeviceInfo, StreamConfig, StreamError, TransferError, Transport,
};

#[cfg(feature = "emulators")]
pub use emulator::{Board, Evk4Emulator, RegisterAccess};
pub use features::{Afk, Etf, EtfMode, FeatureError, Features, RoiMode, SyncMode};
use identify::Endpoints;
pub use registers::{BIASES, Erc, Op, Roi};
use registers::{MAX_ANSWER, reg, tz};

/// Timeout of each command transfer (OpenEB: 1000 ms).
pub const COMMAND_TIMEOUT: Duration = Duration::from_secs(1);
/// OpenEB reads with 20 transfers...
pub const DEFAULT_TRANSFERS: usize = 20;
/// ... of 128 KiB.
pub const DEFAULT_TRANSFER_LEN: usize = 128 * 1024;
/// A read of the data endpoint before start that waits this long for nothing ends the drain
/// (hardware; 2 ms on emulators, whose FIFO answers at once).
pub const DRAIN_TIMEOUT: Duration = Duration::from_millis(100);
/// Most reads of one drain (a board that keeps sending is started anyway).
pub const MAX_DRAIN_READS: usize = 1024;

/// The USB filter of EVK4 (and EVK3) boards. The serial is not in the USB descriptor: it is
/// checked after opening, with [`Evk4::serial`].
#[must_use]
pub fn device_filter() -> DeviceFilter {
    DeviceFilter {
        vendor_id: registers::VID,
        product_ids: vec![registers::PID_EVK4, registers::PID_EVK3],
        serial: None,
        bus_address: None,
    }
}

/// What went wrong with a command answer.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum AnswerError {
    /// Shorter than its 8-byte header or than the payload the command needs.
    TooShort,
    /// The header's length disagrees with the bytes received.
    SizeMismatch,
    /// The device does not implement the command.
    NotImplemented,
    /// The device reported a failure (with its error code when it sent one).
    Failed(Option<u32>),
    /// The answer is for another property, device or address.
    Mismatch,
}

/// Why an EVK4 operation failed.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum Evk4Error {
    /// The device is not an EVK3/EVK4.
    #[error("not a Prophesee EVK4: {vendor_id:04x}:{product_id:04x}")]
    NotEvk4 {
        /// idVendor.
        vendor_id: u16,
        /// idProduct.
        product_id: u16,
    },
    /// A command transfer failed.
    #[error("command {property:#010x}: {error}")]
    Transfer {
        /// The command's property.
        property: u32,
        /// The transfer error.
        error: TransferError,
    },
    /// The device sent a bad or failed answer.
    #[error("command {property:#010x}: bad answer ({error:?})")]
    Answer {
        /// The command's property.
        property: u32,
        /// What was wrong.
        error: AnswerError,
    },
    /// The device answered with something that is not text where a name was expected.
    #[error("command {0:#010x}: the answer is not a NUL-terminated string list")]
    Strings(u32),
    /// The data stream could not start.
    #[error("data stream: {0}")]
    Stream(#[from] StreamError),
    /// A filter's memory initialisation did not report done (its `initialization` register).
    #[error("filter initialisation not done (register {0:#06x})")]
    FilterInit(u32),
    /// The configuration descriptor could not be read.
    #[error("GET_DESCRIPTOR(CONFIGURATION): {0}")]
    Descriptor(TransferError),
    /// The USB configuration has no Treuzell interface: not a board of this protocol.
    #[error(
        "{vendor_id:04x}:{product_id:04x} has no Treuzell interface (class 0xff, subclass 0x19, \
         protocol 0, bulk endpoints IN, OUT, IN); found {found}. PID 00f4 is also used by older \
         Prophesee boards on the FX3 protocol, which panoptes does not drive"
    )]
    NoTreuzellInterface {
        /// idVendor.
        vendor_id: u16,
        /// idProduct.
        product_id: u16,
        /// The interfaces the descriptor lists (or why it could not be read).
        found: identify::InterfaceSearchError,
    },
    /// The board's firmware is older than OpenEB accepts.
    #[error(
        "firmware {} of board {serial} is older than {}, the oldest OpenEB accepts on an \
         EVK3/EVK4: update the board's firmware (Prophesee's firmware updater, \
         support.prophesee.ai)",
        identify::version(*release), identify::version(identify::MIN_FIRMWARE)
    )]
    Firmware {
        /// The board's serial.
        serial: String,
        /// Its release version.
        release: u32,
    },
    /// The sensor is not an IMX636.
    #[error(
        "unsupported sensor: {what} (register 0x14 = {sensor_id:#010x}, register 0xF128 & 3 = \
         {variant:#04b}; device `{device}`, compatible {compatible}); panoptes supports the \
         IMX636 (0x14 = 0xa0401806, 0xF128 & 3 = 0b00) of the EVK4 and EVK3 HD"
    )]
    UnsupportedSensor {
        /// What registers 0x14 and 0xF128 say.
        what: &'static str,
        /// Register 0x14.
        sensor_id: u32,
        /// Register 0xF128 & 3.
        variant: u32,
        /// Device 0's name.
        device: String,
        /// Device 0's compatible strings.
        compatible: String,
    },
    /// A read of the data endpoint before start failed.
    #[error("draining the data endpoint {endpoint:#04x}: {error}")]
    Drain {
        /// The endpoint.
        endpoint: u8,
        /// The transfer error.
        error: TransferError,
    },
}

impl Evk4Error {
    /// Whether the device went away (unplugged): the caller should reopen it.
    #[must_use]
    pub fn is_gone(&self) -> bool {
        matches!(
            self,
            Evk4Error::Transfer {
                error: TransferError::NoDevice,
                ..
            } | Evk4Error::Stream(StreamError::Transfer(TransferError::NoDevice))
                | Evk4Error::Descriptor(TransferError::NoDevice)
                | Evk4Error::Drain {
                    error: TransferError::NoDevice,
                    ..
                }
        )
    }
}

/// What the board says about itself at open.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Evk4Info {
    /// USB descriptor and position.
    pub usb: DeviceInfo,
    /// Serial number as OpenEB prints it (hex, at least 8 digits).
    pub serial: String,
    /// Firmware release version (`major << 16 | minor << 8 | patch`).
    pub release_version: u32,
    /// Firmware build date (Unix seconds).
    pub build_date: u64,
    /// Devices behind the board.
    pub devices: u32,
    /// Name of device 0 (`CCam5 Imx636 Event-Based Camera`).
    pub device_name: String,
    /// Compatible strings of device 0 (`psee,ccam5_imx636`, ...).
    pub compatible: Vec<String>,
    /// Register 0x14 (the sensor id: 0xA0401806 for the IMX636).
    pub sensor_id: u32,
    /// The Treuzell interface and its endpoints.
    pub endpoints: Endpoints,
    /// Factory bias values, in [`BIASES`] order: `0xFF & register`, read by
    /// [`Evk4::configure`] after the init sequence (whose reset pulse loads them: OpenEB builds
    /// `Imx636_LL_Biases` after `TzIssdDevice`'s init); zeros before the first configure.
    pub factory_biases: [u8; 13],
}

/// The configurable part of an EVK4.
#[derive(Debug, Clone, PartialEq)]
pub struct Evk4Config {
    /// Bias offsets from the factory values, in [`BIASES`] order (OpenEB's convention).
    pub bias_offsets: [i32; 13],
    /// Hardware ROI (line masks); `None` = the whole sensor, no ROI words written.
    pub roi: Option<Roi>,
    /// Event-rate controller; `None` = bypassed.
    pub erc: Option<Erc>,
    /// External trigger input (EXT_TRIGGER words in the stream).
    pub trigger_in: bool,
    /// Data transfers in the ring.
    pub transfers: usize,
    /// Bytes per transfer.
    pub transfer_len: usize,
    /// Honour the sequences' delays (false for emulators: about 2.5 s saved per open).
    pub delays: bool,
    /// Anti-flicker, event trail filter, ROI/RONI mode, sync mode ([`features`]).
    pub features: Features,
}

impl Default for Evk4Config {
    fn default() -> Self {
        Evk4Config {
            bias_offsets: [0; 13],
            roi: None,
            erc: None,
            trigger_in: true,
            transfers: DEFAULT_TRANSFERS,
            transfer_len: DEFAULT_TRANSFER_LEN,
            delays: true,
            features: Features::default(),
        }
    }
}

/// One command answer, in a fixed buffer.
struct Answer {
    buf: [u8; MAX_ANSWER],
    len: usize,
}

impl Answer {
    fn payload(&self) -> &[u8] {
        &self.buf[8..self.len]
    }

    fn u32_at(&self, i: usize) -> Option<u32> {
        let p = self.payload();
        p.get(4 * i..4 * i + 4)
            .map(|b| u32::from_le_bytes([b[0], b[1], b[2], b[3]]))
    }

    fn u64_at(&self, i: usize) -> Option<u64> {
        let p = self.payload();
        p.get(8 * i..8 * i + 8).map(|b| {
            let mut a = [0u8; 8];
            a.copy_from_slice(b);
            u64::from_le_bytes(a)
        })
    }
}

/// An opened EVK4.
#[derive(Debug)]
pub struct Evk4<T: Transport> {
    transport: T,
    info: Evk4Info,
    config: Option<Evk4Config>,
    /// Register writes sent so far (runtime changes report how many they took).
    writes: u64,
    /// Started (the pixels are out of reset).
    streaming: bool,
    /// Bytes the last drain before start read.
    drained: u64,
}

impl<T: Transport> Evk4<T> {
    /// Checks VID/PID and the Treuzell interface, reads the board's identity (release version,
    /// build date, serial, device count, device 0's name and compatible strings) and refuses a
    /// firmware older than 3.8.0, then reads the sensor id (0x14, 0xF128) and refuses anything
    /// but an IMX636. Nothing is written to the board.
    ///
    /// # Errors
    /// [`Evk4Error`] of the failed check or command: [`Evk4Error::NoTreuzellInterface`],
    /// [`Evk4Error::Firmware`], [`Evk4Error::UnsupportedSensor`] name what was found.
    pub fn open(mut transport: T) -> Result<Self, Evk4Error> {
        let usb = transport.info().clone();
        if usb.vendor_id != registers::VID
            || ![registers::PID_EVK4, registers::PID_EVK3].contains(&usb.product_id)
        {
            return Err(Evk4Error::NotEvk4 {
                vendor_id: usb.vendor_id,
                product_id: usb.product_id,
            });
        }
        let endpoints = treuzell_endpoints(&mut transport, &usb)?;
        if endpoints.interface != 0 {
            transport
                .claim_interface(endpoints.interface)
                .map_err(Evk4Error::Descriptor)?;
        }
        let mut cam = Evk4 {
            transport,
            info: Evk4Info {
                usb,
                serial: String::new(),
                release_version: 0,
                build_date: 0,
                devices: 0,
                device_name: String::new(),
                compatible: Vec::new(),
                sensor_id: 0,
                endpoints,
                factory_biases: [0; 13],
            },
            config: None,
            writes: 0,
            streaming: false,
            drained: 0,
        };
        let short = |property| Evk4Error::Answer {
            property,
            error: AnswerError::TooShort,
        };
        let a = cam.command(tz::RELEASE_VERSION, &[])?;
        cam.info.release_version = a.u32_at(0).ok_or(short(tz::RELEASE_VERSION))?;
        let a = cam.command(tz::BUILD_DATE, &[])?;
        cam.info.build_date = a.u64_at(0).ok_or(short(tz::BUILD_DATE))?;
        cam.info.serial = cam.serial()?;
        // OpenEB `TzLibUSBBoardCommand`: EVK3/EVK4 firmware older than 3.8.0 is refused.
        if cam.info.release_version < identify::MIN_FIRMWARE {
            return Err(Evk4Error::Firmware {
                serial: cam.info.serial.clone(),
                release: cam.info.release_version,
            });
        }
        let a = cam.command(tz::DEVICES, &[])?;
        cam.info.devices = a.u32_at(0).ok_or(short(tz::DEVICES))?;
        cam.info.device_name = cam
            .strings(tz::DEVICE_NAME)?
            .into_iter()
            .next()
            .unwrap_or_default();
        cam.info.compatible = cam.strings(tz::DEVICE_COMPATIBLE)?;
        // OpenEB `TzImx636::can_build`, before any write (the init sequence follows).
        let id = cam.read_register(identify::SENSOR_ID_REGISTER)?;
        let variant = cam.read_register(identify::VARIANT_REGISTER)? & 3;
        cam.info.sensor_id = id;
        if let Err(what) = identify::check_sensor(id, variant) {
            return Err(Evk4Error::UnsupportedSensor {
                what,
                sensor_id: id,
                variant,
                device: cam.info.device_name.clone(),
                compatible: cam.info.compatible.join(", "),
            });
        }
        Ok(cam)
    }

    /// Bytes the last [`start`](Self::start) drained from the data endpoint (words a previous
    /// session left in the board).
    #[must_use]
    pub fn drained_bytes(&self) -> u64 {
        self.drained
    }

    /// Register writes sent since open (each [`write_register`](Self::write_register)).
    #[must_use]
    pub fn register_writes(&self) -> u64 {
        self.writes
    }

    /// What the board reported at open.
    #[must_use]
    pub fn info(&self) -> &Evk4Info {
        &self.info
    }

    /// The configuration last applied.
    #[must_use]
    pub fn config(&self) -> Option<&Evk4Config> {
        self.config.as_ref()
    }

    /// The transport (for emulator inspection in tests).
    pub fn transport(&self) -> &T {
        &self.transport
    }

    /// Sends one command frame and checks its answer (OpenEB `transfer_tz_frame` and
    /// `swap_and_check_answer`).
    fn command(&mut self, property: u32, payload: &[u32]) -> Result<Answer, Evk4Error> {
        let mut frame = [0u8; 8 + 4 * 8];
        let n = 8 + 4 * payload.len();
        debug_assert!(n <= frame.len());
        frame[..4].copy_from_slice(&property.to_le_bytes());
        frame[4..8].copy_from_slice(&((4 * payload.len()) as u32).to_le_bytes());
        for (i, v) in payload.iter().enumerate() {
            frame[8 + 4 * i..12 + 4 * i].copy_from_slice(&v.to_le_bytes());
        }
        let transfer = |error| Evk4Error::Transfer { property, error };
        let answer_error = |error| Evk4Error::Answer { property, error };
        let sent = self
            .transport
            .bulk_out(
                self.info.endpoints.command_out,
                &frame[..n],
                COMMAND_TIMEOUT,
            )
            .map_err(transfer)?;
        if sent != n {
            return Err(transfer(TransferError::Io));
        }
        let mut a = Answer {
            buf: [0; MAX_ANSWER],
            len: 0,
        };
        a.len = self
            .transport
            .bulk_in(self.info.endpoints.command_in, &mut a.buf, COMMAND_TIMEOUT)
            .map_err(transfer)?;
        if a.len < 8 {
            return Err(answer_error(AnswerError::TooShort));
        }
        let got = u32::from_le_bytes([a.buf[0], a.buf[1], a.buf[2], a.buf[3]]);
        let size = u32::from_le_bytes([a.buf[4], a.buf[5], a.buf[6], a.buf[7]]);
        if size as usize != a.len - 8 {
            return Err(answer_error(AnswerError::SizeMismatch));
        }
        if got == tz::UNKNOWN_CMD {
            return Err(answer_error(AnswerError::NotImplemented));
        }
        if got == property | tz::FAILURE_FLAG {
            return Err(answer_error(AnswerError::Failed(a.u32_at(2))));
        }
        if got != property {
            return Err(answer_error(AnswerError::Mismatch));
        }
        Ok(a)
    }

    /// The NUL-terminated strings of a device-strings command for device 0.
    fn strings(&mut self, property: u32) -> Result<Vec<String>, Evk4Error> {
        let a = self.command(property, &[0])?;
        let p = a.payload();
        if p.len() < 5 || p[p.len() - 1] != 0 {
            return Err(Evk4Error::Strings(property));
        }
        p[4..p.len() - 1]
            .split(|&b| b == 0)
            .map(|s| {
                std::str::from_utf8(s)
                    .map(str::to_owned)
                    .map_err(|_| Evk4Error::Strings(property))
            })
            .collect()
    }

    /// The board's serial number (`TZ_PROP_SERIAL`), formatted as OpenEB does: lowercase hex
    /// of the 64-bit value (or the 32-bit one some boards send), at least 8 digits.
    ///
    /// # Errors
    /// [`Evk4Error`] of the command.
    pub fn serial(&mut self) -> Result<String, Evk4Error> {
        let a = self.command(tz::SERIAL, &[])?;
        match (a.u64_at(0), a.u32_at(0)) {
            (Some(v), _) => Ok(format!("{v:08x}")),
            (None, Some(v)) => Ok(format!("{v:08x}")),
            (None, None) => Err(Evk4Error::Answer {
                property: tz::SERIAL,
                error: AnswerError::TooShort,
            }),
        }
    }

    /// Reads one sensor register (device 0).
    ///
    /// # Errors
    /// [`Evk4Error`] of the command; [`AnswerError::Mismatch`] when the answer is for another
    /// device or address.
    pub fn read_register(&mut self, address: u32) -> Result<u32, Evk4Error> {
        let property = tz::DEVICE_REG32;
        let a = self.command(property, &[0, address, 1])?;
        let mismatch = Evk4Error::Answer {
            property,
            error: AnswerError::Mismatch,
        };
        if a.u32_at(0) != Some(0) || a.u32_at(1) != Some(address) {
            return Err(mismatch);
        }
        let value = a.u32_at(2).ok_or(Evk4Error::Answer {
            property,
            error: AnswerError::TooShort,
        })?;
        self.transport
            .trace_register(panoptes_usb::RegisterOp::Read, address, value);
        Ok(value)
    }

    /// Writes one sensor register (device 0).
    ///
    /// # Errors
    /// [`Evk4Error`] of the command.
    pub fn write_register(&mut self, address: u32, value: u32) -> Result<(), Evk4Error> {
        let property = tz::DEVICE_REG32 | tz::WRITE_FLAG;
        let a = self.command(property, &[0, address, value])?;
        self.writes += 1;
        self.transport
            .trace_register(panoptes_usb::RegisterOp::Write, address, value);
        if a.u32_at(0) != Some(0) || a.u32_at(1) != Some(address) {
            return Err(Evk4Error::Answer {
                property,
                error: AnswerError::Mismatch,
            });
        }
        Ok(())
    }

    /// Runs a register sequence; delays only when `delays`.
    ///
    /// # Errors
    /// [`Evk4Error`] of the first failed command.
    pub fn run(&mut self, ops: &[Op], delays: bool) -> Result<(), Evk4Error> {
        for op in ops {
            match *op {
                Op::Write(a, v) => self.write_register(a, v)?,
                Op::WriteField(a, v, mask) => {
                    let old = self.read_register(a)?;
                    self.write_register(a, (old & !mask) | (v & mask))?;
                }
                Op::Delay(us) => {
                    if delays {
                        std::thread::sleep(Duration::from_micros(u64::from(us)));
                    }
                }
            }
        }
        Ok(())
    }

    /// Resets and initialises the sensor (`stop`, `destroy`, `init`, OpenEB `TzIssdDevice`),
    /// runs the post-init steps of OpenEB's `TzImx636` constructor ([`registers::POST_INIT`]),
    /// puts the event filters in bypass ([`registers::FILTERS_BYPASS`]), reads the factory
    /// biases (OpenEB `Imx636LLBias`: `0xFF & register`, after init's reset pulse, so that
    /// the values a previous session wrote are not taken for factory ones), then writes every
    /// setting of `config`: all 13 biases, the ROI words (the whole sensor when none is set, as
    /// both upstreams write one) and `roi_ctrl` with the pixels held in reset, the ERC program,
    /// the EDF trigger-input bit.
    ///
    /// # Errors
    /// [`Evk4Error`] of the first failed command.
    pub fn configure(&mut self, config: &Evk4Config) -> Result<(), Evk4Error> {
        let d = config.delays;
        self.run(registers::STOP, d)?;
        self.streaming = false;
        self.run(registers::DESTROY, d)?;
        self.run(registers::INIT, d)?;
        self.run(registers::POST_INIT, d)?;
        self.run(registers::FILTERS_BYPASS, d)?;
        for (i, b) in BIASES.iter().enumerate() {
            self.info.factory_biases[i] = (self.read_register(b.address)? & 0xFF) as u8;
        }
        self.config = None;
        self.update(config)
    }

    /// Writes the settings of `config` that differ from the last applied ones (all of them
    /// after [`configure`](Self::configure)'s init).
    ///
    /// # Errors
    /// [`Evk4Error`] of the first failed command.
    pub fn update(&mut self, config: &Evk4Config) -> Result<(), Evk4Error> {
        let old = self.config.clone();
        for (i, b) in BIASES.iter().enumerate() {
            if old
                .as_ref()
                .is_none_or(|o| o.bias_offsets[i] != config.bias_offsets[i])
            {
                let word =
                    registers::bias_word(self.info.factory_biases[i], config.bias_offsets[i]);
                self.write_register(b.address, word)?;
            }
        }
        let mode_changed = old
            .as_ref()
            .is_some_and(|o| o.features.roi_mode != config.features.roi_mode);
        if old.as_ref().is_none_or(|o| o.roi != config.roi) || mode_changed {
            // The whole sensor when no window is set: OpenEB's `Gen41ROICommand` and
            // neuromorphic-drivers' first `update_configuration` both write the masks.
            let (xs, ys) = config.roi.unwrap_or(Roi::FULL).words();
            for (i, w) in xs.iter().enumerate() {
                self.write_register(reg::TD_ROI_X + 4 * i as u32, *w)?;
            }
            for (i, w) in ys.iter().enumerate() {
                self.write_register(reg::TD_ROI_Y + 4 * i as u32, *w)?;
            }
            // RONI only with a window: without one the full sensor is the region of interest.
            let mode = if config.roi.is_some() {
                config.features.roi_mode
            } else {
                RoiMode::Roi
            };
            self.write_register(reg::ROI_CTRL, features::roi_ctrl(mode, self.streaming))?;
        }
        if old.as_ref().is_none_or(|o| o.erc != config.erc) {
            for (a, v) in registers::erc_sequence(config.erc) {
                self.write_register(a, v)?;
            }
        }
        if old
            .as_ref()
            .is_none_or(|o| o.trigger_in != config.trigger_in)
        {
            self.write_register(reg::EDF_CONTROL, registers::edf_control(config.trigger_in))?;
        }
        // After `configure`'s init the features are at their defaults: filters bypassed (the
        // post-init steps), standalone time base (INIT writes `time_base_ctrl` = 0x644).
        let defaults = Features::default();
        let old_features = old.as_ref().map_or(&defaults, |o| &o.features);
        self.update_features(Some(old_features), &config.features)?;
        self.config = Some(config.clone());
        Ok(())
    }

    /// Drains the data endpoint of what the board still holds (neuromorphic-drivers
    /// `prophesee_evk4.rs` `open`: bulk reads of endpoint 0x81 until one times out or is empty,
    /// before `start`), starts the bulk data stream, then the sensor
    /// (`issd_evk3_imx636_start`, whose `roi_ctrl` write releases the pixels' reset).
    ///
    /// # Errors
    /// [`Evk4Error`] of the failed step.
    pub fn start(&mut self) -> Result<BulkStream, Evk4Error> {
        let c = self.config.clone().unwrap_or_default();
        let timeout = if c.delays {
            DRAIN_TIMEOUT
        } else {
            Duration::from_millis(2)
        };
        self.drained = self.drain(c.transfer_len.max(1), timeout)?;
        let stream = self.transport.start_stream(StreamConfig::new(
            self.info.endpoints.data,
            c.transfer_len,
            c.transfers,
        ))?;
        self.streaming = true;
        self.run(registers::START, c.delays)?;
        Ok(stream)
    }

    /// Reads the data endpoint until a read of `len` bytes times out or is empty (at most
    /// [`MAX_DRAIN_READS`] reads); returns the bytes read.
    fn drain(&mut self, len: usize, timeout: Duration) -> Result<u64, Evk4Error> {
        let endpoint = self.info.endpoints.data;
        let mut buf = vec![0u8; len];
        let mut total = 0u64;
        for _ in 0..MAX_DRAIN_READS {
            match self.transport.bulk_in(endpoint, &mut buf, timeout) {
                Ok(0) | Err(TransferError::Timeout) => break,
                Ok(n) => total += n as u64,
                Err(error) => return Err(Evk4Error::Drain { endpoint, error }),
            }
        }
        Ok(total)
    }

    /// Stops the sensor (`issd_evk3_imx636_stop`), then the stream.
    ///
    /// # Errors
    /// [`Evk4Error`] of the first failed command (the stream is stopped anyway).
    pub fn stop(&mut self, mut stream: BulkStream) -> Result<(), Evk4Error> {
        let delays = self.config.as_ref().is_none_or(|c| c.delays);
        let r = self.run(registers::STOP, delays);
        self.streaming = false;
        stream.stop();
        r
    }
}

/// Reads the configuration descriptor and finds the Treuzell interface in it.
fn treuzell_endpoints<T: Transport>(
    transport: &mut T,
    usb: &DeviceInfo,
) -> Result<Endpoints, Evk4Error> {
    let mut head = [0u8; 9];
    let n = transport
        .control_in(0x80, 0x06, 0x0200, 0, &mut head, COMMAND_TIMEOUT)
        .map_err(Evk4Error::Descriptor)?;
    let total = if n >= 4 {
        usize::from(u16::from_le_bytes([head[2], head[3]]))
    } else {
        n
    };
    let mut config = vec![0u8; total.max(n)];
    let n = transport
        .control_in(0x80, 0x06, 0x0200, 0, &mut config, COMMAND_TIMEOUT)
        .map_err(Evk4Error::Descriptor)?;
    config.truncate(n);
    identify::treuzell_interface(&config).map_err(|found| Evk4Error::NoTreuzellInterface {
        vendor_id: usb.vendor_id,
        product_id: usb.product_id,
        found,
    })
}
