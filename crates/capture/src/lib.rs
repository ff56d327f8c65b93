//! The capture file format (`docs/capture-format.md` is its contract, byte for byte).
//!
//! A capture is what crossed a set of wires, with times: the sensor UARTs at the MCU's pins, the
//! barometer's words, switch states and pilot PWM widths, and both directions of the MCU ↔ board link.
//! The simulator writes captures, `nav-daemon run` records the link into one, and the replays read
//! them, so a stream recorded on the helicopter or made by an independent tool is replayed through the
//! same code.
//!
//! ```text
//! header  : magic "HELICAP1" (8 bytes) | version u16 = 1 | header length u16 = 16 | reserved u32 = 0
//! record  : t_ns u64 | source u8 | length u16 | bytes[length]
//! ```
//!
//! All little-endian. `t_ns` is the time of the chunk's first byte at the wire, ns from the start of the
//! capture, and records are in non-decreasing time order. UART bytes in one record went out back to
//! back at the line's baud rate from that time: the latest [`LineSettings`] record of the line (source
//! 7), or, in a capture without one, the speed the reader assumes for it.

#![deny(missing_docs)]

use std::fmt;
use std::io::{self, Read, Write};

/// The first 8 bytes of every capture.
pub const MAGIC: [u8; 8] = *b"HELICAP1";
/// The format version this code reads and writes.
pub const VERSION: u16 = 1;
/// Header length in bytes.
pub const HEADER_LEN: u16 = 16;
/// Bytes before a record's payload.
pub const RECORD_HEADER_LEN: usize = 11;

/// Where a record's bytes came from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
#[repr(u8)]
pub enum Source {
    /// 3DM-GX1 → MCU UART bytes.
    Imu = 0,
    /// u-blox → MCU UART bytes.
    Gps = 1,
    /// HMR2300 → MCU UART bytes.
    Mag = 2,
    /// MS5534 conversion results from this time on: D1 u16, D2 u16 (4 bytes).
    BaroSample = 3,
    /// MS5534 calibration words W1..W4, u16 each (8 bytes), once at the start.
    BaroCalibration = 4,
    /// Landing-gear switch states from this time on: bit k = switch k closed (1 byte).
    Switches = 5,
    /// Pilot PWM pulse widths rising at this time, µs, u16 × 6 (12 bytes; 0 = no pulse).
    PilotPwm = 6,
    /// A UART line's settings from this time on ([`LineSettings`], 8 bytes).
    LineSettings = 7,
    /// MCU → board link bytes.
    LinkToBoard = 16,
    /// Board → MCU link bytes.
    LinkToMcu = 17,
    /// Truth or annotations (free-form text, UTF-8), ignored by replays.
    Note = 255,
}

impl Source {
    /// The source with this wire value.
    pub const fn from_wire(v: u8) -> Option<Self> {
        Some(match v {
            0 => Self::Imu,
            1 => Self::Gps,
            2 => Self::Mag,
            3 => Self::BaroSample,
            4 => Self::BaroCalibration,
            5 => Self::Switches,
            6 => Self::PilotPwm,
            7 => Self::LineSettings,
            16 => Self::LinkToBoard,
            17 => Self::LinkToMcu,
            255 => Self::Note,
            _ => return None,
        })
    }

    /// The payload length the source requires, if fixed.
    pub const fn fixed_len(self) -> Option<usize> {
        match self {
            Self::BaroSample => Some(4),
            Self::BaroCalibration => Some(8),
            Self::Switches => Some(1),
            Self::PilotPwm => Some(12),
            Self::LineSettings => Some(LineSettings::LEN),
            _ => None,
        }
    }

    /// Whether the source is a UART line (its payload is bytes on the wire, timed by its baud rate).
    pub const fn is_uart(self) -> bool {
        matches!(
            self,
            Self::Imu | Self::Gps | Self::Mag | Self::LinkToBoard | Self::LinkToMcu
        )
    }
}

/// Parity of a UART line.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Parity {
    /// No parity bit.
    None = 0,
    /// Odd parity.
    Odd = 1,
    /// Even parity.
    Even = 2,
}

/// A UART line's settings (source 7): which line, its speed and its character framing, from the
/// record's time on.
///
/// ```text
/// line u8 (the line's source id: 0, 1, 2, 16 or 17) | baud u32 | data bits u8 (5-9) | parity u8 (0 none, 1 odd, 2 even) | stop bits u8 (1 or 2)
/// ```
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct LineSettings {
    /// The line: a UART source ([`Source::is_uart`]).
    pub line: Source,
    /// Bits per second.
    pub baud: u32,
    /// Data bits per character, 5-9.
    pub data_bits: u8,
    /// Parity.
    pub parity: Parity,
    /// Stop bits, 1 or 2.
    pub stop_bits: u8,
}

impl LineSettings {
    /// Payload length.
    pub const LEN: usize = 8;

    /// `line` at `baud`, 8 data bits, no parity, 1 stop bit (every line of this helicopter).
    pub const fn uart_8n1(line: Source, baud: u32) -> Self {
        Self {
            line,
            baud,
            data_bits: 8,
            parity: Parity::None,
            stop_bits: 1,
        }
    }

    /// Whether the framing is 8N1.
    pub const fn is_8n1(&self) -> bool {
        self.data_bits == 8 && matches!(self.parity, Parity::None) && self.stop_bits == 1
    }

    /// Bit times per character: start bit, data bits, parity bit, stop bits (8N1: 10).
    pub const fn bits_per_char(&self) -> u32 {
        let parity = match self.parity {
            Parity::None => 0,
            Parity::Odd | Parity::Even => 1,
        };
        1 + self.data_bits as u32 + parity + self.stop_bits as u32
    }

    /// The payload.
    pub fn encode(&self) -> [u8; Self::LEN] {
        let b = self.baud.to_le_bytes();
        [
            self.line as u8,
            b[0],
            b[1],
            b[2],
            b[3],
            self.data_bits,
            self.parity as u8,
            self.stop_bits,
        ]
    }

    /// Reads a payload; the error says which field is wrong.
    pub fn decode(bytes: &[u8]) -> Result<Self, &'static str> {
        let [line, b0, b1, b2, b3, data_bits, parity, stop_bits] = *bytes else {
            return Err("payload must be 8 bytes");
        };
        let line = Source::from_wire(line)
            .filter(|s| s.is_uart())
            .ok_or("line is not a UART source (0, 1, 2, 16 or 17)")?;
        let baud = u32::from_le_bytes([b0, b1, b2, b3]);
        if baud == 0 {
            return Err("baud is 0");
        }
        if !(5..=9).contains(&data_bits) {
            return Err("data bits not in 5-9");
        }
        let parity = match parity {
            0 => Parity::None,
            1 => Parity::Odd,
            2 => Parity::Even,
            _ => return Err("parity not 0, 1 or 2"),
        };
        if !(1..=2).contains(&stop_bits) {
            return Err("stop bits not 1 or 2");
        }
        Ok(Self {
            line,
            baud,
            data_bits,
            parity,
            stop_bits,
        })
    }
}

/// One record.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Record {
    /// Time of the first byte, ns from the start of the capture.
    pub t_ns: u64,
    /// Where it came from.
    pub source: Source,
    /// The bytes.
    pub bytes: Vec<u8>,
}

impl Record {
    /// The line settings a [`Source::LineSettings`] record carries (a reader has checked them).
    pub fn line_settings(&self) -> Option<LineSettings> {
        match self.source {
            Source::LineSettings => LineSettings::decode(&self.bytes).ok(),
            _ => None,
        }
    }
}

/// Why a capture cannot be read.
#[derive(Debug)]
pub enum CaptureError {
    /// Reading failed.
    Io(io::Error),
    /// The file does not start with [`MAGIC`].
    BadMagic {
        /// The first bytes found.
        found: Vec<u8>,
    },
    /// A version this code does not read.
    UnsupportedVersion {
        /// The version found.
        found: u16,
    },
    /// The header length field is not [`HEADER_LEN`].
    BadHeader {
        /// The header length found.
        found: u16,
    },
    /// The file ends inside a record.
    Truncated {
        /// Byte offset of the record.
        offset: u64,
    },
    /// A record's source byte is not a known source.
    UnknownSource {
        /// Byte offset of the record.
        offset: u64,
        /// The source byte.
        found: u8,
    },
    /// A fixed-size record has the wrong length.
    BadLength {
        /// Byte offset of the record.
        offset: u64,
        /// The source.
        source: Source,
        /// The length found.
        found: usize,
    },
    /// A line-settings record (source 7) whose fields are out of range.
    BadLineSettings {
        /// Byte offset of the record.
        offset: u64,
        /// Which field, and how.
        why: &'static str,
    },
    /// A record's time is earlier than the previous one's.
    TimeGoesBack {
        /// Byte offset of the record.
        offset: u64,
        /// Its time.
        t_ns: u64,
        /// The previous record's time.
        previous_ns: u64,
    },
}

impl fmt::Display for CaptureError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::Io(e) => write!(f, "read error: {e}"),
            Self::BadMagic { found } => write!(
                f,
                "not a capture: expected magic \"HELICAP1\", found {found:02x?}"
            ),
            Self::UnsupportedVersion { found } => write!(
                f,
                "capture version {found} not supported (this build reads {VERSION})"
            ),
            Self::BadHeader { found } => {
                write!(f, "capture header length {found}, expected {HEADER_LEN}")
            }
            Self::Truncated { offset } => {
                write!(f, "capture truncated in the record at byte {offset}")
            }
            Self::UnknownSource { offset, found } => {
                write!(f, "record at byte {offset}: unknown source {found}")
            }
            Self::BadLength {
                offset,
                source,
                found,
            } => {
                write!(
                    f,
                    "record at byte {offset}: {source:?} must be {} bytes, found {found}",
                    source.fixed_len().unwrap_or(0)
                )
            }
            Self::BadLineSettings { offset, why } => {
                write!(f, "record at byte {offset}: line settings: {why}")
            }
            Self::TimeGoesBack {
                offset,
                t_ns,
                previous_ns,
            } => {
                write!(f, "record at byte {offset}: time {t_ns} ns is before the previous record's {previous_ns} ns")
            }
        }
    }
}

impl std::error::Error for CaptureError {}

impl From<io::Error> for CaptureError {
    fn from(e: io::Error) -> Self {
        Self::Io(e)
    }
}

/// Writes a capture.
pub struct CaptureWriter<W: Write> {
    out: W,
    last_ns: u64,
}

impl<W: Write> CaptureWriter<W> {
    /// Writes the header.
    pub fn new(mut out: W) -> io::Result<Self> {
        out.write_all(&MAGIC)?;
        out.write_all(&VERSION.to_le_bytes())?;
        out.write_all(&HEADER_LEN.to_le_bytes())?;
        out.write_all(&0u32.to_le_bytes())?;
        Ok(Self { out, last_ns: 0 })
    }

    /// Appends a record; chunks longer than 65535 bytes are split (the next part's time is the same,
    /// which a replay reads as "back to back"). A time before the previous record's is raised to it.
    ///
    /// Each record reaches the underlying writer in one `write_all` (header and payload together),
    /// so a buffered writer's file ends on a record boundary after every flush of its buffer: a
    /// recorder killed between two flushes leaves a capture that reads to its last flush.
    pub fn write(&mut self, t_ns: u64, source: Source, bytes: &[u8]) -> io::Result<()> {
        let t_ns = t_ns.max(self.last_ns);
        self.last_ns = t_ns;
        // An empty chunk is still a record (a note, a marker); `chunks` would yield nothing for it.
        let parts: Vec<&[u8]> = if bytes.is_empty() {
            vec![bytes]
        } else {
            bytes.chunks(usize::from(u16::MAX)).collect()
        };
        let mut record =
            Vec::with_capacity(RECORD_HEADER_LEN + bytes.len().min(usize::from(u16::MAX)));
        for chunk in parts {
            record.clear();
            record.extend_from_slice(&t_ns.to_le_bytes());
            record.push(source as u8);
            record.extend_from_slice(&(chunk.len() as u16).to_le_bytes());
            record.extend_from_slice(chunk);
            self.out.write_all(&record)?;
        }
        Ok(())
    }

    /// Appends a line-settings record (source 7): `settings.line` runs so from `t_ns` on. A writer
    /// puts one at the start of the capture for each UART line it records, before the line's bytes.
    pub fn write_line_settings(&mut self, t_ns: u64, settings: &LineSettings) -> io::Result<()> {
        self.write(t_ns, Source::LineSettings, &settings.encode())
    }

    /// Flushes the underlying writer (a recorder flushes now and then, so a kill loses little).
    pub fn flush(&mut self) -> io::Result<()> {
        self.out.flush()
    }

    /// Flushes and returns the writer.
    pub fn finish(mut self) -> io::Result<W> {
        self.out.flush()?;
        Ok(self.out)
    }
}

/// What [`salvage`] kept of a damaged capture.
#[derive(Debug)]
pub struct Salvage {
    /// Records copied.
    pub records: u64,
    /// Bytes of the input in those records and the header.
    pub bytes_kept: u64,
    /// Why the copy stopped, if not at the end of the input: the first damage.
    pub stopped_by: Option<CaptureError>,
}

impl fmt::Display for Salvage {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "{} records kept ({} bytes)",
            self.records, self.bytes_kept
        )?;
        match &self.stopped_by {
            None => write!(f, "; the capture was intact"),
            Some(e) => write!(f, "; stopped at the first damage: {e}"),
        }
    }
}

/// Copies every record of `input` before its first damage (a record cut by the end of the file,
/// an unknown source, a wrong fixed length, a time going back) into a new capture on `output`: a
/// recording cut by a crash or damaged in one record header replays up to the damage instead of
/// being refused whole. A damaged file header is an error (there is nothing to salvage).
pub fn salvage<R: Read, W: Write>(input: R, output: W) -> Result<Salvage, CaptureError> {
    let mut reader = CaptureReader::new(input)?;
    let mut writer = CaptureWriter::new(output).map_err(CaptureError::Io)?;
    let mut out = Salvage {
        records: 0,
        bytes_kept: u64::from(HEADER_LEN),
        stopped_by: None,
    };
    loop {
        match reader.next_record() {
            Ok(Some(r)) => {
                writer
                    .write(r.t_ns, r.source, &r.bytes)
                    .map_err(CaptureError::Io)?;
                out.records += 1;
                out.bytes_kept += (RECORD_HEADER_LEN + r.bytes.len()) as u64;
            }
            Ok(None) => break,
            Err(CaptureError::Io(e)) => return Err(CaptureError::Io(e)),
            Err(e) => {
                out.stopped_by = Some(e);
                break;
            }
        }
    }
    writer.finish().map_err(CaptureError::Io)?;
    Ok(out)
}

/// Whether `bytes` start like a capture (so that a tool can accept raw streams too).
pub fn is_capture(bytes: &[u8]) -> bool {
    bytes.starts_with(&MAGIC)
}

/// Reads a capture, record by record.
pub struct CaptureReader<R: Read> {
    input: R,
    offset: u64,
    previous_ns: u64,
}

impl<R: Read> CaptureReader<R> {
    /// Reads and checks the header.
    pub fn new(mut input: R) -> Result<Self, CaptureError> {
        let mut header = [0u8; 16];
        let n = read_full(&mut input, &mut header)?;
        if n < 8 || header[..8] != MAGIC {
            return Err(CaptureError::BadMagic {
                found: header[..n.min(8)].to_vec(),
            });
        }
        if n < 16 {
            return Err(CaptureError::Truncated { offset: 0 });
        }
        let version = u16::from_le_bytes([header[8], header[9]]);
        if version != VERSION {
            return Err(CaptureError::UnsupportedVersion { found: version });
        }
        let len = u16::from_le_bytes([header[10], header[11]]);
        if len != HEADER_LEN {
            return Err(CaptureError::BadHeader { found: len });
        }
        Ok(Self {
            input,
            offset: 16,
            previous_ns: 0,
        })
    }

    /// The next record, `None` at the end of the file.
    pub fn next_record(&mut self) -> Result<Option<Record>, CaptureError> {
        let mut head = [0u8; RECORD_HEADER_LEN];
        let offset = self.offset;
        match read_full(&mut self.input, &mut head)? {
            0 => return Ok(None),
            RECORD_HEADER_LEN => {}
            _ => return Err(CaptureError::Truncated { offset }),
        }
        let mut t = [0u8; 8];
        t.copy_from_slice(&head[..8]);
        let t_ns = u64::from_le_bytes(t);
        let source = Source::from_wire(head[8]).ok_or(CaptureError::UnknownSource {
            offset,
            found: head[8],
        })?;
        let len = usize::from(u16::from_le_bytes([head[9], head[10]]));
        let mut bytes = vec![0u8; len];
        if read_full(&mut self.input, &mut bytes)? != len {
            return Err(CaptureError::Truncated { offset });
        }
        if let Some(fixed) = source.fixed_len() {
            if fixed != len {
                return Err(CaptureError::BadLength {
                    offset,
                    source,
                    found: len,
                });
            }
        }
        if source == Source::LineSettings {
            LineSettings::decode(&bytes)
                .map_err(|why| CaptureError::BadLineSettings { offset, why })?;
        }
        if t_ns < self.previous_ns {
            return Err(CaptureError::TimeGoesBack {
                offset,
                t_ns,
                previous_ns: self.previous_ns,
            });
        }
        self.previous_ns = t_ns;
        self.offset += (RECORD_HEADER_LEN + len) as u64;
        Ok(Some(Record {
            t_ns,
            source,
            bytes,
        }))
    }
}

impl<R: Read> Iterator for CaptureReader<R> {
    type Item = Result<Record, CaptureError>;
    fn next(&mut self) -> Option<Self::Item> {
        self.next_record().transpose()
    }
}

fn read_full(input: &mut impl Read, buf: &mut [u8]) -> io::Result<usize> {
    let mut n = 0;
    while n < buf.len() {
        match input.read(&mut buf[n..]) {
            Ok(0) => break,
            Ok(k) => n += k,
            Err(e) if e.kind() == io::ErrorKind::Interrupted => {}
            Err(e) => return Err(e),
        }
    }
    Ok(n)
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn capture(records: &[(u64, Source, Vec<u8>)]) -> Vec<u8> {
        let mut w = CaptureWriter::new(Vec::new()).expect("vec");
        for (t, s, b) in records {
            w.write(*t, *s, b).expect("vec");
        }
        w.finish().expect("vec")
    }

    #[test]
    fn bytes_are_exactly_the_documented_layout() {
        let bytes = capture(&[(0x0102_0304_0506_0708, Source::Switches, vec![0x03])]);
        assert_eq!(&bytes[..16], b"HELICAP1\x01\x00\x10\x00\x00\x00\x00\x00");
        assert_eq!(&bytes[16..], &[8, 7, 6, 5, 4, 3, 2, 1, 5, 1, 0, 3]);
    }

    #[test]
    fn salvage_keeps_every_record_before_the_damage() {
        let records: Vec<(u64, Source, Vec<u8>)> = (0..10u64)
            .map(|k| (k * 1000, Source::Imu, vec![k as u8; 31]))
            .collect();
        let good = capture(&records);
        let reads = |bytes: &[u8]| -> Vec<Record> {
            CaptureReader::new(bytes)
                .expect("header")
                .collect::<Result<_, _>>()
                .expect("records")
        };
        // An intact capture comes out the same.
        let mut out = Vec::new();
        let s = salvage(good.as_slice(), &mut out).expect("salvage");
        assert_eq!((s.records, s.stopped_by.is_none()), (10, true));
        assert_eq!(out, good);
        // Cut inside the 8th record (a crash): the 7 before it, and the reader refuses the cut one.
        let record_len = RECORD_HEADER_LEN + 31;
        let cut = &good[..16 + 7 * record_len + 20];
        assert!(CaptureReader::new(cut)
            .expect("header")
            .collect::<Result<Vec<_>, _>>()
            .is_err());
        let mut out = Vec::new();
        let s = salvage(cut, &mut out).expect("salvage");
        assert_eq!(s.records, 7);
        assert!(
            matches!(s.stopped_by, Some(CaptureError::Truncated { .. })),
            "{s}"
        );
        assert_eq!(reads(&out).len(), 7);
        assert_eq!(s.bytes_kept as usize, 16 + 7 * record_len);
        // A damaged record header in the middle (an unknown source): the 4 before it.
        let mut damaged = good.clone();
        damaged[16 + 4 * record_len + 8] = 99;
        let mut out = Vec::new();
        let s = salvage(damaged.as_slice(), &mut out).expect("salvage");
        assert_eq!(s.records, 4);
        assert_eq!(reads(&out), reads(&good)[..4].to_vec());
        // Nothing to salvage without a header.
        assert!(salvage(&b"NOTACAPTURE....."[..], Vec::new()).is_err());
    }

    /// Every record reaches the writer whole, so a buffered file ends on a record boundary at each
    /// flush of its buffer.
    #[test]
    fn each_record_is_one_write() {
        struct Writes(Vec<usize>);
        impl Write for Writes {
            fn write(&mut self, b: &[u8]) -> io::Result<usize> {
                self.0.push(b.len());
                Ok(b.len())
            }
            fn flush(&mut self) -> io::Result<()> {
                Ok(())
            }
        }
        let mut w = CaptureWriter::new(Writes(Vec::new())).expect("header");
        w.write(5, Source::Gps, &[1, 2, 3]).expect("write");
        w.write(6, Source::Note, &[]).expect("write");
        let writes = w.finish().expect("finish").0;
        assert_eq!(
            &writes[writes.len() - 2..],
            &[RECORD_HEADER_LEN + 3, RECORD_HEADER_LEN]
        );
    }

    /// The hex bytes of the doc's ```text block that follows `marker`.
    fn doc_hex(marker: &str) -> Vec<u8> {
        let doc = include_str!("../../../docs/capture-format.md");
        let after = &doc[doc.find(marker).expect("marker in the doc")..];
        let block = after
            .split("```text\n")
            .nth(1)
            .and_then(|b| b.split("```").next())
            .expect("a text block after the marker");
        block
            .split_whitespace()
            .map(|h| u8::from_str_radix(h, 16).expect("hex byte"))
            .collect()
    }

    #[test]
    fn line_settings_are_exactly_the_documented_bytes() {
        let gps = LineSettings::uart_8n1(Source::Gps, 115_200);
        let mut w = CaptureWriter::new(Vec::new()).expect("vec");
        w.write_line_settings(0, &gps).expect("vec");
        let bytes = w.finish().expect("vec");
        assert_eq!(
            &bytes[16..],
            doc_hex("Example: the GPS line at 115200").as_slice()
        );
        assert_eq!(gps.bits_per_char(), 10);
        let records: Vec<Record> = CaptureReader::new(bytes.as_slice())
            .expect("header")
            .collect::<Result<_, _>>()
            .expect("records");
        assert_eq!(records[0].line_settings(), Some(gps));
        let odd = LineSettings {
            data_bits: 7,
            parity: Parity::Even,
            stop_bits: 2,
            ..LineSettings::uart_8n1(Source::LinkToMcu, 9600)
        };
        assert_eq!(LineSettings::decode(&odd.encode()), Ok(odd));
        assert_eq!(odd.bits_per_char(), 11);
        assert!(!odd.is_8n1());
    }

    #[test]
    fn a_capture_without_line_settings_reads_as_before() {
        // The bytes of a version-1 file written before source 7 existed.
        let mut old = b"HELICAP1\x01\x00\x10\x00\x00\x00\x00\x00".to_vec();
        old.extend([5, 0, 0, 0, 0, 0, 0, 0, 1, 2, 0, 0xB5, 0x62]);
        let records: Vec<Record> = CaptureReader::new(old.as_slice())
            .expect("header")
            .collect::<Result<_, _>>()
            .expect("records");
        assert_eq!(records.len(), 1);
        assert_eq!(
            (
                records[0].t_ns,
                records[0].source,
                records[0].line_settings()
            ),
            (5, Source::Gps, None)
        );
    }

    #[test]
    fn bad_line_settings_are_rejected_with_the_field() {
        let err = |payload: [u8; 8]| -> String {
            let bytes = capture(&[(0, Source::LineSettings, payload.to_vec())]);
            match CaptureReader::new(bytes.as_slice()).map(|r| r.collect::<Result<Vec<_>, _>>()) {
                Err(e) | Ok(Err(e)) => e.to_string(),
                Ok(Ok(_)) => "ok".into(),
            }
        };
        let good = LineSettings::uart_8n1(Source::Imu, 38_400).encode();
        assert_eq!(err(good), "ok");
        let with = |k: usize, v: u8| {
            let mut p = good;
            p[k] = v;
            p
        };
        assert_eq!(
            err(with(0, 3)),
            "record at byte 16: line settings: line is not a UART source (0, 1, 2, 16 or 17)"
        );
        assert_eq!(
            err([0, 0, 0, 0, 0, 8, 0, 1]),
            "record at byte 16: line settings: baud is 0"
        );
        assert_eq!(
            err(with(5, 4)),
            "record at byte 16: line settings: data bits not in 5-9"
        );
        assert_eq!(
            err(with(6, 3)),
            "record at byte 16: line settings: parity not 0, 1 or 2"
        );
        assert_eq!(
            err(with(7, 0)),
            "record at byte 16: line settings: stop bits not 1 or 2"
        );
        let short = capture(&[(0, Source::LineSettings, vec![1, 0, 0x96, 0])]);
        assert_eq!(
            CaptureReader::new(short.as_slice())
                .expect("header")
                .next()
                .map(|r| r.map_err(|e| e.to_string())),
            Some(Err(
                "record at byte 16: LineSettings must be 8 bytes, found 4".into()
            ))
        );
    }

    #[test]
    fn bad_files_are_rejected_with_a_clear_error() {
        let good = capture(&[
            (5, Source::Imu, vec![1, 2, 3]),
            (9, Source::BaroSample, vec![0; 4]),
        ]);
        let err = |b: &[u8]| -> String {
            match CaptureReader::new(b).map(|r| r.collect::<Result<Vec<_>, _>>()) {
                Err(e) | Ok(Err(e)) => e.to_string(),
                Ok(Ok(_)) => "ok".into(),
            }
        };
        assert_eq!(err(&good), "ok");
        assert!(err(b"GARBAGE!").starts_with("not a capture"));
        let mut v2 = good.clone();
        v2[8] = 2;
        assert_eq!(
            err(&v2),
            "capture version 2 not supported (this build reads 1)"
        );
        assert_eq!(
            err(&good[..good.len() - 1]),
            "capture truncated in the record at byte 30"
        );
        let mut unknown = good.clone();
        unknown[16 + 8] = 99;
        assert_eq!(err(&unknown), "record at byte 16: unknown source 99");
        let bad_len = capture(&[(0, Source::BaroSample, vec![0; 3])]);
        assert_eq!(
            err(&bad_len),
            "record at byte 16: BaroSample must be 4 bytes, found 3"
        );
        let mut back = good.clone();
        back[30] = 1; // second record's time 1 < 5
        assert_eq!(
            err(&back),
            "record at byte 30: time 1 ns is before the previous record's 5 ns"
        );
    }

    proptest! {
        #[test]
        fn round_trip(chunks in proptest::collection::vec((0u64..1_000_000, proptest::collection::vec(any::<u8>(), 0..300)), 0..20)) {
            let mut t = 0;
            let records: Vec<(u64, Source, Vec<u8>)> = chunks.into_iter().map(|(dt, b)| { t += dt; (t, Source::Gps, b) }).collect();
            let bytes = capture(&records);
            let back: Vec<Record> = CaptureReader::new(bytes.as_slice()).expect("header").collect::<Result<_, _>>().expect("records");
            prop_assert_eq!(back.len(), records.len());
            for (r, (t, s, b)) in back.iter().zip(records.iter()) {
                prop_assert_eq!((r.t_ns, r.source, &r.bytes), (*t, *s, b));
            }
        }
    }
}
