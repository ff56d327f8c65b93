//! `[telemetry]`: MAVLink 2 to a ground station (`heli-telemetry`, `docs/ground-station.md`), and
//! [`Tunable`]: a loaded configuration that a ground station may change one key at a time, each
//! change checked by the loader's own rules before anything uses it.

use std::path::{Path, PathBuf};

use toml::Value;

use crate::check::{show, Ctx, Num, Rule};
use crate::raw::{self, RawFile};
use crate::{ConfigError, DaemonConfig};

/// The streamed messages, in the order of [`TelemetryConfig::rates_hz`]; each is a key of
/// `[telemetry.rates_hz]`.
pub const TELEMETRY_STREAMS: [&str; 12] = [
    "heartbeat",
    "attitude",
    "attitude_quaternion",
    "local_position_ned",
    "global_position_int",
    "gps_raw_int",
    "scaled_pressure",
    "highres_imu",
    "servo_output_raw",
    "rc_channels",
    "estimator_status",
    "sys_status",
];

/// The fastest a message can be streamed, Hz: the sensor frame's rate (one snapshot per frame).
pub const MAX_STREAM_HZ: f64 = 75.0;

/// Where the MAVLink datagrams go, as MAVProxy spells it.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Endpoint {
    /// `udpout:HOST:PORT`: send to HOST:PORT (a ground station listening there, QGroundControl's
    /// 14550), and take its answers from the same socket.
    UdpOut {
        /// Host name or address.
        host: String,
        /// UDP port.
        port: u16,
    },
    /// `udpin:HOST:PORT`: listen on HOST:PORT and send to whoever last sent a datagram there.
    UdpIn {
        /// Address to bind (0.0.0.0: every interface).
        host: String,
        /// UDP port.
        port: u16,
    },
}

impl Endpoint {
    /// What a valid endpoint looks like (the errors' expectation).
    pub const EXPECTED: &'static str =
        "\"udpout:HOST:PORT\" or \"udpin:HOST:PORT\" (PORT from 1 to 65535)";

    /// Parses `udpout:HOST:PORT` or `udpin:HOST:PORT`.
    pub fn parse(text: &str) -> Result<Self, String> {
        let bad = || format!("expected {}, found {text:?}", Self::EXPECTED);
        let (kind, rest) = text.split_once(':').ok_or_else(bad)?;
        let (host, port) = rest.rsplit_once(':').ok_or_else(bad)?;
        let port: u16 = port.parse().ok().filter(|p| *p > 0).ok_or_else(bad)?;
        if host.trim().is_empty() {
            return Err(bad());
        }
        let host = host.to_owned();
        match kind {
            "udpout" => Ok(Self::UdpOut { host, port }),
            "udpin" => Ok(Self::UdpIn { host, port }),
            _ => Err(bad()),
        }
    }
}

impl std::fmt::Display for Endpoint {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Self::UdpOut { host, port } => write!(f, "udpout:{host}:{port}"),
            Self::UdpIn { host, port } => write!(f, "udpin:{host}:{port}"),
        }
    }
}

/// `[telemetry]`, validated.
#[derive(Debug, Clone, PartialEq)]
pub struct TelemetryConfig {
    /// Whether the daemon streams at all (a `--mavlink` flag enables it too).
    pub enable: bool,
    /// Our MAVLink system id (1-255).
    pub system_id: u8,
    /// Our MAVLink component id (1-255; 1 is MAV_COMP_ID_AUTOPILOT1).
    pub component_id: u8,
    /// Where the datagrams go.
    pub endpoint: Endpoint,
    /// MAVLink 2 message signing (`signing = true`, with `signing_key_file` and
    /// `signing_link_id`): what stands between a stranger's radio and the set point. `None`: off
    /// (the default), every message is taken as before.
    pub signing: Option<SigningConfig>,
    /// Each stream's rate, Hz, in [`TELEMETRY_STREAMS`] order; 0 turns a stream off.
    pub rates_hz: [f64; 12],
    /// The same stream also over the MCU's telemetry radio: DOWNLINK frames on the serial link,
    /// the radio's bytes back in UPLINK frames (`docs/protocol.md`, "Radio frames"); `nav-daemon
    /// run` only (the link is its). Off by default.
    pub radio: bool,
}

impl Default for TelemetryConfig {
    fn default() -> Self {
        let mut rates_hz = [10.0; 12];
        rates_hz[0] = 1.0;
        Self {
            enable: false,
            system_id: 1,
            component_id: 1,
            endpoint: Endpoint::UdpOut {
                host: "127.0.0.1".to_owned(),
                port: 14550,
            },
            signing: None,
            rates_hz,
            radio: false,
        }
    }
}

/// What `telemetry.signing_key_file` holds (the errors' expectation).
const KEY_FILE_EXPECTED: &str =
    "the path of a file holding the 32-byte secret key as 64 hexadecimal characters";

/// `[telemetry] signing = true`: where the secret key is and our link id. The key itself is never
/// in the configuration (which a ground station may write back, and which is shared): only the
/// path of a file readable by its owner alone ([`load_signing_key`]).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct SigningConfig {
    /// The key file (a relative path in the configuration is resolved against the configuration
    /// file's directory).
    pub key_file: PathBuf,
    /// Our link id in the signatures we send (0-255; MAVLink signing's "link id" tells a
    /// vehicle's links apart in the receivers' replay state).
    pub link_id: u8,
}

/// The secret key of MAVLink 2 signing from `path`: 64 hexadecimal characters (32 bytes, as
/// `mavproxy`'s and QGroundControl's passphrase hashes print), surrounding white space allowed.
/// Refused, as `ssh` refuses a private key, when the file's permissions let its group or anyone
/// else read or write it (on Unix). Errors name the file and `telemetry.signing_key_file`; they
/// never show the file's content.
pub fn load_signing_key(path: &Path) -> Result<[u8; 32], ConfigError> {
    const KEY: &str = "telemetry.signing_key_file";
    let invalid = |expected: &str, found: String| ConfigError::Invalid {
        path: path.to_owned(),
        key: KEY.to_owned(),
        expected: expected.to_owned(),
        found,
    };
    let unreadable = |e: std::io::Error| invalid("a readable key file", e.to_string());
    let meta = std::fs::metadata(path).map_err(unreadable)?;
    if !meta.is_file() {
        return Err(invalid("a regular file", "not a regular file".to_owned()));
    }
    #[cfg(unix)]
    {
        use std::os::unix::fs::PermissionsExt;
        let mode = meta.permissions().mode() & 0o777;
        if mode & 0o077 != 0 {
            return Err(invalid(
                "a file its owner alone can read (chmod 600)",
                format!("permissions {mode:04o}"),
            ));
        }
    }
    let text = std::fs::read_to_string(path).map_err(unreadable)?;
    let hex = text.trim();
    let expected = "64 hexadecimal characters (32 bytes)";
    if hex.len() != 64 || !hex.bytes().all(|b| b.is_ascii_hexdigit()) {
        // The length and the kind only: the content is a secret, even a wrong one.
        let found = if hex.bytes().all(|b| b.is_ascii_hexdigit()) {
            format!("{} hexadecimal characters", hex.len())
        } else {
            format!("{} characters, not all hexadecimal", hex.chars().count())
        };
        return Err(invalid(expected, found));
    }
    let mut key = [0u8; 32];
    for (k, pair) in key.iter_mut().zip(hex.as_bytes().chunks(2)) {
        let digits = std::str::from_utf8(pair).unwrap_or("");
        *k = u8::from_str_radix(digits, 16)
            .map_err(|_| invalid(expected, "not hexadecimal".into()))?;
    }
    Ok(key)
}

/// The rule of a stream's rate: the heartbeat from 0.2 to 10 Hz (a ground station calls a vehicle
/// lost after a few seconds without one), the others from 0 (off) to the frame rate.
fn rate_rule(stream: usize) -> Num {
    match stream {
        0 => Num::new(Rule::Range(0.2, 10.0), "hertz"),
        _ => Num::new(Rule::Range(0.0, MAX_STREAM_HZ), "hertz"),
    }
}

fn rate_leaf(r: &raw::RawRates, stream: usize) -> &raw::Leaf {
    match stream {
        0 => &r.heartbeat,
        1 => &r.attitude,
        2 => &r.attitude_quaternion,
        3 => &r.local_position_ned,
        4 => &r.global_position_int,
        5 => &r.gps_raw_int,
        6 => &r.scaled_pressure,
        7 => &r.highres_imu,
        8 => &r.servo_output_raw,
        9 => &r.rc_channels,
        10 => &r.estimator_status,
        _ => &r.sys_status,
    }
}

/// `[telemetry]`.
pub(crate) fn telemetry(
    cx: Ctx<'_>,
    t: Option<&raw::RawTelemetry>,
) -> Result<TelemetryConfig, ConfigError> {
    let mut out = TelemetryConfig::default();
    let Some(t) = t else { return Ok(out) };
    let boolean = |key: &str, v: &Value| match v {
        Value::Boolean(b) => Ok(*b),
        other => Err(cx.invalid(key, "true or false", show(other))),
    };
    if let Some(v) = &t.enable {
        out.enable = boolean("telemetry.enable", v)?;
    }
    if let Some(v) = &t.radio {
        out.radio = boolean("telemetry.radio", v)?;
    }
    if let Some(v) = &t.system_id {
        out.system_id =
            u8::try_from(cx.integer("telemetry.system_id", v, 1, 255, "")?).unwrap_or(1);
    }
    if let Some(v) = &t.component_id {
        out.component_id =
            u8::try_from(cx.integer("telemetry.component_id", v, 1, 255, "")?).unwrap_or(1);
    }
    if let Some(v) = &t.endpoint {
        let text = cx.string("telemetry.endpoint", v, Endpoint::EXPECTED)?;
        out.endpoint = Endpoint::parse(text)
            .map_err(|_| cx.invalid("telemetry.endpoint", Endpoint::EXPECTED, show(v)))?;
    }
    let signing = match &t.signing {
        Some(v) => boolean("telemetry.signing", v)?,
        None => false,
    };
    let key_file = match &t.signing_key_file {
        Some(v) => {
            let text = cx.string("telemetry.signing_key_file", v, KEY_FILE_EXPECTED)?;
            if text.trim().is_empty() {
                return Err(cx.invalid("telemetry.signing_key_file", KEY_FILE_EXPECTED, show(v)));
            }
            // Relative to the configuration file's directory, as the file's reader sees it.
            let path = Path::new(text);
            Some(match cx.path.parent() {
                Some(dir) if path.is_relative() => dir.join(path),
                _ => path.to_owned(),
            })
        }
        None => None,
    };
    let link_id = match &t.signing_link_id {
        Some(v) => {
            u8::try_from(cx.integer("telemetry.signing_link_id", v, 0, 255, "")?).unwrap_or(0)
        }
        None => 0,
    };
    if signing {
        let key_file = key_file.ok_or_else(|| ConfigError::Missing {
            path: cx.path.to_owned(),
            key: "telemetry.signing_key_file".to_owned(),
            expected: format!("{KEY_FILE_EXPECTED} (signing = true needs one)"),
        })?;
        out.signing = Some(SigningConfig { key_file, link_id });
    }
    if let Some(r) = &t.rates_hz {
        for (k, name) in TELEMETRY_STREAMS.iter().enumerate() {
            if let Some(v) = rate_leaf(r, k) {
                out.rates_hz[k] =
                    cx.number(&format!("telemetry.rates_hz.{name}"), v, rate_rule(k))?;
            }
        }
    }
    Ok(out)
}

/// A loaded configuration as one merged TOML table, so that a key can be changed at run time and
/// the result checked by the loader's own rules ([`Tunable::with_numbers`]): the whole file
/// converts, or the error names the key, and `self` is untouched either way.
#[derive(Debug, Clone)]
pub struct Tunable {
    table: toml::Table,
    path: PathBuf,
    /// The configuration the table converts to.
    pub config: DaemonConfig,
}

impl Tunable {
    /// The configuration text `text` (its errors name `path`).
    pub fn parse_str(text: &str, path: &Path) -> Result<Self, ConfigError> {
        let config = crate::parse_str(text, path)?;
        let table: toml::Table = toml::from_str(text).map_err(|e| ConfigError::Syntax {
            path: path.to_owned(),
            line: 0,
            column: 0,
            message: e.to_string(),
        })?;
        Ok(Self {
            table,
            path: path.to_owned(),
            config,
        })
    }

    /// Several files, each over the ones before it ([`crate::load_layers`]).
    pub fn load_layers(paths: &[PathBuf]) -> Result<Self, ConfigError> {
        let config = crate::load_layers(paths)?;
        let mut table = toml::Table::new();
        for path in paths {
            let text = std::fs::read_to_string(path).map_err(|source| ConfigError::Io {
                path: path.clone(),
                source,
            })?;
            let t: toml::Table = toml::from_str(&text).map_err(|e| ConfigError::Syntax {
                path: path.clone(),
                line: 0,
                column: 0,
                message: e.to_string(),
            })?;
            crate::merge(&mut table, &t);
        }
        Ok(Self {
            table,
            path: config.source_path.clone(),
            config,
        })
    }

    /// The number at a dotted key (`control.q.position`, `control.hover_ned_m[2]`), if the file
    /// sets it.
    pub fn number(&self, key: &str) -> Option<f64> {
        match lookup(&self.table, key)? {
            Value::Float(f) => Some(*f),
            Value::Integer(i) => Some(*i as f64),
            _ => None,
        }
    }

    /// This configuration with each dotted key set to its value, checked as the loader checks a
    /// file (every key's rule, every cross-check): all the changes or none. An error names the
    /// file and the key.
    pub fn with_numbers(&self, changes: &[(&str, f64)]) -> Result<Self, ConfigError> {
        let mut table = self.table.clone();
        for (key, value) in changes {
            set(&mut table, key, *value).ok_or_else(|| ConfigError::UnknownKey {
                path: self.path.clone(),
                key: (*key).to_owned(),
            })?;
        }
        let raw: RawFile =
            Value::Table(table.clone())
                .try_into()
                .map_err(|e: toml::de::Error| ConfigError::Syntax {
                    path: self.path.clone(),
                    line: 0,
                    column: 0,
                    message: e.to_string(),
                })?;
        let config = crate::convert::convert(&raw, &self.path)?;
        Ok(Self {
            table,
            path: self.path.clone(),
            config,
        })
    }

    /// The configuration as one TOML file (what a ground station's "write to file" saves).
    pub fn to_toml_string(&self) -> String {
        toml::to_string(&self.table).unwrap_or_default()
    }
}

/// `name` or `name[i]`.
fn split_index(part: &str) -> (&str, Option<usize>) {
    match part.split_once('[') {
        Some((name, rest)) => (name, rest.trim_end_matches(']').parse().ok()),
        None => (part, None),
    }
}

fn lookup<'a>(table: &'a toml::Table, key: &str) -> Option<&'a Value> {
    let mut parts = key.split('.').peekable();
    let mut t = table;
    while let Some(part) = parts.next() {
        let (name, index) = split_index(part);
        let v = t.get(name)?;
        let v = match index {
            Some(i) => v.as_array()?.get(i)?,
            None => v,
        };
        if parts.peek().is_none() {
            return Some(v);
        }
        t = v.as_table()?;
    }
    None
}

/// Sets a number at a dotted key, creating the tables on its way (a key the file leaves at its
/// default); an array element must exist, a table's in an array of tables too
/// (`imu.notches[0].centre_hz`). `None`: the path crosses a value that is not a table.
fn set(table: &mut toml::Table, key: &str, value: f64) -> Option<()> {
    let parts: Vec<&str> = key.split('.').collect();
    let (last, tables) = parts.split_last()?;
    let mut t = table;
    for part in tables {
        t = match split_index(part) {
            (name, Some(i)) => t.get_mut(name)?.as_array_mut()?.get_mut(i)?,
            (name, None) => t
                .entry(name.to_owned())
                .or_insert_with(|| Value::Table(toml::Table::new())),
        }
        .as_table_mut()?;
    }
    let (name, index) = split_index(last);
    match index {
        None => {
            t.insert(name.to_owned(), Value::Float(value));
        }
        Some(i) => {
            let slot = t.get_mut(name)?.as_array_mut()?.get_mut(i)?;
            *slot = Value::Float(value);
        }
    }
    Some(())
}

#[cfg(test)]
mod tests {
    use super::*;

    const SHIPPED: &str = include_str!("../../../config/paper-heli.toml");

    fn shipped() -> Tunable {
        Tunable::parse_str(SHIPPED, Path::new("config/paper-heli.toml")).expect("shipped file")
    }

    #[test]
    fn the_defaults_stream_at_ten_hertz_to_the_ground_station_port() {
        let t = &shipped().config.telemetry;
        assert_eq!(t.rates_hz[0], 1.0);
        assert!(t.rates_hz[1..].iter().all(|r| *r == 10.0));
        assert_eq!(t.endpoint.to_string(), "udpout:127.0.0.1:14550");
        assert!(t.signing.is_none(), "signing is off unless asked");
        assert!(!t.radio, "the radio is off unless asked");
        let text = format!("{SHIPPED}\n[telemetry]\nradio = true\n");
        let radio = crate::parse_str(&text, Path::new("x.toml")).expect("radio = true");
        assert!(radio.telemetry.radio);
    }

    #[test]
    fn a_bad_telemetry_key_names_the_file_and_the_key() {
        for (line, key) in [
            (
                "[telemetry]\nendpoint = \"tcp:1.2.3.4:5\"",
                "telemetry.endpoint",
            ),
            (
                "[telemetry]\nendpoint = \"udpout:h:0\"",
                "telemetry.endpoint",
            ),
            ("[telemetry]\nsystem_id = 0", "telemetry.system_id"),
            ("[telemetry]\nsigning = 1", "telemetry.signing"),
            (
                "[telemetry]\nsigning_key_file = 3",
                "telemetry.signing_key_file",
            ),
            (
                "[telemetry]\nsigning_key_file = \"k\"\nsigning_link_id = 256",
                "telemetry.signing_link_id",
            ),
            ("[telemetry]\nradio = 1", "telemetry.radio"),
            (
                "[telemetry.rates_hz]\nattitude = 80.0",
                "telemetry.rates_hz.attitude",
            ),
            (
                "[telemetry.rates_hz]\nheartbeat = 0.0",
                "telemetry.rates_hz.heartbeat",
            ),
        ] {
            let text = format!("{SHIPPED}\n{line}\n");
            let e = crate::parse_str(&text, Path::new("x.toml")).expect_err(line);
            let m = e.to_string();
            assert!(m.starts_with(&format!("x.toml: {key}: expected")), "{m}");
        }
        let text = format!("{SHIPPED}\n[telemetry]\nenpoint = \"udpin:0.0.0.0:14550\"\n");
        let m = crate::parse_str(&text, Path::new("x.toml"))
            .expect_err("typo")
            .to_string();
        assert!(m.contains("telemetry.enpoint: unknown key"), "{m}");
    }

    /// A key file of `content` with `mode`, in a directory of this test's own.
    fn key_file(name: &str, content: &str, mode: u32) -> PathBuf {
        let dir = std::env::temp_dir().join(format!("heli-config-{}-{name}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("temp dir");
        let path = dir.join("mavlink.key");
        std::fs::write(&path, content).expect("write key");
        #[cfg(unix)]
        {
            use std::os::unix::fs::PermissionsExt;
            std::fs::set_permissions(&path, std::fs::Permissions::from_mode(mode)).expect("chmod");
        }
        let _ = mode;
        path
    }

    #[test]
    fn signing_needs_a_key_file_and_takes_the_link_id() {
        let on = format!("{SHIPPED}\n[telemetry]\nsigning = true\n");
        let e = crate::parse_str(&on, Path::new("dir/x.toml")).expect_err("no key file");
        assert_eq!(e.key(), Some("telemetry.signing_key_file"), "{e}");
        assert!(e.to_string().starts_with("dir/x.toml: "), "{e}");
        let text = format!(
            "{SHIPPED}\n[telemetry]\nsigning = true\nsigning_key_file = \"keys/m.key\"\nsigning_link_id = 7\n"
        );
        let c = crate::parse_str(&text, Path::new("dir/x.toml")).expect("signing");
        assert_eq!(
            c.telemetry.signing,
            Some(SigningConfig {
                key_file: PathBuf::from("dir/keys/m.key"),
                link_id: 7
            })
        );
        // A key file named but signing off: off.
        let off = format!("{SHIPPED}\n[telemetry]\nsigning_key_file = \"/k\"\n");
        let c = crate::parse_str(&off, Path::new("x.toml")).expect("off");
        assert!(c.telemetry.signing.is_none());
    }

    #[test]
    fn a_key_file_is_64_hex_characters_its_owner_alone_can_read() {
        let hex = "00112233445566778899aabbccddeeff00112233445566778899AABBCCDDEEFF";
        let good = key_file("good", &format!("{hex}\n"), 0o600);
        let key = load_signing_key(&good).expect("good key");
        assert_eq!(key[0..3], [0x00, 0x11, 0x22]);
        assert_eq!(key[31], 0xFF);
        let short = key_file("short", &hex[..62], 0o600);
        let nonhex = key_file("nonhex", &hex.replace('a', "g"), 0o400);
        let mut bad = vec![short, nonhex, good.with_file_name("absent.key")];
        if cfg!(unix) {
            bad.push(key_file("group", hex, 0o640));
            bad.push(key_file("world", hex, 0o604));
        }
        for path in &bad {
            let e = load_signing_key(path).expect_err("refused");
            let m = e.to_string();
            assert!(
                m.starts_with(&format!(
                    "{}: telemetry.signing_key_file: expected",
                    path.display()
                )),
                "{m}"
            );
            assert!(!m.contains("8899"), "the key is never shown: {m}");
        }
        for path in bad.iter().chain([&good]) {
            if let Some(dir) = path.parent() {
                let _ = std::fs::remove_dir_all(dir);
            }
        }
    }

    #[test]
    fn endpoints_parse_as_mavproxy_spells_them() {
        assert_eq!(
            Endpoint::parse("udpin:0.0.0.0:14551"),
            Ok(Endpoint::UdpIn {
                host: "0.0.0.0".into(),
                port: 14551
            })
        );
        for bad in [
            "udp:1:2",
            "udpout:1.2.3.4",
            "udpout::5",
            "udpout:h:99999",
            "",
        ] {
            assert!(Endpoint::parse(bad).is_err(), "{bad}");
        }
    }

    #[test]
    fn a_change_is_checked_by_the_loaders_rules_and_never_half_applied() {
        let t = shipped();
        let ok = t
            .with_numbers(&[
                ("control.q.position", 2.0),
                ("control.hover_ned_m[2]", -5.0),
            ])
            .expect("valid");
        assert_eq!(ok.config.control.q.position, 2.0);
        assert_eq!(ok.config.control.hover_ned_m[2], -5.0);
        assert_eq!(ok.number("control.hover_ned_m[2]"), Some(-5.0));
        // One good and one bad change: refused whole, naming the bad key; the original unchanged.
        let e = t
            .with_numbers(&[("control.q.position", 3.0), ("control.max_tilt_deg", 200.0)])
            .expect_err("tilt out of range");
        assert_eq!(e.key(), Some("control.max_tilt_deg"), "{e}");
        assert_eq!(t.config.control.q.position, 1.0);
        // A rate that the file leaves at its default: the table is created.
        let r = t
            .with_numbers(&[("telemetry.rates_hz.attitude", 25.0)])
            .expect("rate");
        assert_eq!(r.config.telemetry.rates_hz[1], 25.0);
        assert!(t
            .with_numbers(&[("telemetry.rates_hz.attitude", -1.0)])
            .is_err());
        assert!(t.with_numbers(&[("control.nonsense", 1.0)]).is_err());
        // An entry of an array of tables: the notch the file has, by the loader's rule (below
        // half the IMU rate); a notch it does not have is no key.
        let n = t
            .with_numbers(&[("imu.notches[0].centre_hz", 30.0)])
            .expect("notch");
        assert_eq!(n.config.ekf.notches[0].centre_hz, 30.0);
        let e = t
            .with_numbers(&[("imu.notches[0].bandwidth_hz", 40.0)])
            .expect_err("above Nyquist");
        assert_eq!(e.key(), Some("imu.notches[0].bandwidth_hz"), "{e}");
        let e = t
            .with_numbers(&[("imu.notches[1].centre_hz", 30.0)])
            .expect_err("no second notch");
        assert!(matches!(e, ConfigError::UnknownKey { .. }), "{e}");
        // Written back, it loads to the same configuration.
        let again = Tunable::parse_str(&ok.to_toml_string(), Path::new("y.toml")).expect("reloads");
        assert_eq!(again.config.control, ok.config.control);
    }
}
