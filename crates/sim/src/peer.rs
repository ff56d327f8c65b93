//! PX4's EKF2 as the flight's third column (`--peer-px4`): the same decoded measurements as our
//! filter — each frame's [`FrameInput`], as the daemon's measurement layer made it — go to EKF2 too
//! (`heli-peer-px4`), and its estimate is written beside ours, to `peer_px4.csv`, row for row with
//! `truth.csv`. EKF2 flies nothing: the commands come from our loop.
//!
//! The column is a cargo feature (`px4`) because EKF2's build needs libclang and a C++ compiler,
//! which the README's main command must not require.

#[cfg(feature = "px4")]
use std::fs::File;
use std::io;
#[cfg(feature = "px4")]
use std::io::{BufWriter, Write};
use std::path::Path;

use heli_ekf::filter::EkfConfig;
use heli_ekf::geodesy::LocalNed;
use nav_daemon::measure::FrameInput;

use crate::flight::FlightError;

/// The peer's estimate file in the output directory.
pub const PEER_CSV: &str = "peer_px4.csv";

/// What EKF2 is handed of a frame: its measurements as the daemon's measurement layer passes them
/// on, less the barometer read-out while the layer counts the raw words stuck (5 s of identical
/// words in flight, `nav_daemon::measure::BARO_STUCK_SAMPLES`). The layer used to refuse those
/// itself; it now passes them on for our filter to decide (`heli_ekf::baro_watch`), and EKF2, which
/// has no such watch, keeps the input it had.
pub fn peer_input(input: &FrameInput, baro_words_stuck: bool) -> std::borrow::Cow<'_, FrameInput> {
    use heli_ekf::filter::Aid;
    if !baro_words_stuck || !input.aids.iter().any(|a| matches!(a.aid, Aid::Baro(_))) {
        return std::borrow::Cow::Borrowed(input);
    }
    let mut kept = input.clone();
    kept.aids.retain(|a| !matches!(a.aid, Aid::Baro(_)));
    std::borrow::Cow::Owned(kept)
}

/// The peer's CSV header: the estimate's column names where they mean the same thing.
pub const PEER_CSV_HEADER: &str = "t_s,x_m,y_m,z_m,vn_mps,ve_mps,vd_mps,roll_deg,pitch_deg,yaw_deg,p_radps,q_radps,r_radps,attitude_valid,position_valid,control_status";

/// EKF2 fed frame by frame, and its CSV.
#[cfg(feature = "px4")]
pub struct PeerColumn {
    peer: heli_peer_px4::Px4Peer,
    out: BufWriter<File>,
}

#[cfg(feature = "px4")]
impl PeerColumn {
    /// The peer of our filter configured as `ekf`, at a site whose magnetic declination is
    /// `declination_deg`, writing into `dir`.
    pub fn new(ekf: &EkfConfig, declination_deg: f64, dir: &Path) -> Result<Self, FlightError> {
        let config = heli_peer_px4::PeerConfig::like(ekf, declination_deg);
        let peer = heli_peer_px4::Px4Peer::new(&config)
            .map_err(|e| FlightError::Setup(format!("PX4 EKF2 peer: {e}")))?;
        let path = dir.join(PEER_CSV);
        let file = File::create(&path).map_err(|e| FlightError::Io(path.clone(), e))?;
        let mut out = BufWriter::new(file);
        writeln!(out, "{PEER_CSV_HEADER}").map_err(|e| FlightError::Io(path, e))?;
        Ok(Self { peer, out })
    }

    /// Hands one frame's measurements to EKF2.
    pub fn on_frame(&mut self, input: &FrameInput) {
        self.peer.on_frame(input);
    }

    /// Writes EKF2's estimate now: horizontally in `frame` (the one the truth row is in), vertically
    /// above EKF2's start (the barometer's first reading, like ours).
    pub fn write_row(&mut self, t_s: f64, frame: &LocalNed) -> io::Result<()> {
        let e = self.peer.estimate();
        let p = e.position_in(frame);
        let v = e.velocity_ned_mps;
        let (roll, pitch, yaw) = e.attitude.euler_angles();
        let w = e.rates_radps;
        writeln!(
            self.out,
            "{t_s:.6},{:.4},{:.4},{:.4},{:.4},{:.4},{:.4},{:.4},{:.4},{:.4},{:.5},{:.5},{:.5},{},{},{:#x}",
            p.x,
            p.y,
            p.z,
            v.x,
            v.y,
            v.z,
            roll.to_degrees(),
            pitch.to_degrees(),
            yaw.to_degrees(),
            w.x,
            w.y,
            w.z,
            u8::from(e.attitude_valid),
            u8::from(e.position_valid),
            e.control_status
        )
    }

    /// Flushes the CSV.
    pub fn flush(&mut self) -> io::Result<()> {
        self.out.flush()
    }
}

/// Without EKF2 in the build there is no peer: the type has no values, and asking for one fails.
#[cfg(not(feature = "px4"))]
pub enum PeerColumn {}

#[cfg(not(feature = "px4"))]
impl PeerColumn {
    /// Always an error: this build has no EKF2.
    pub fn new(_ekf: &EkfConfig, _declination_deg: f64, _dir: &Path) -> Result<Self, FlightError> {
        Err(FlightError::Setup(
            "--peer-px4: this heli-sim was built without PX4 EKF2; build it with `--features px4` (needs libclang-dev)".into(),
        ))
    }

    /// Unreachable: there is no peer.
    pub fn on_frame(&mut self, _input: &FrameInput) {
        match *self {}
    }

    /// Unreachable: there is no peer.
    pub fn write_row(&mut self, _t_s: f64, _frame: &LocalNed) -> io::Result<()> {
        match *self {}
    }

    /// Unreachable: there is no peer.
    pub fn flush(&mut self) -> io::Result<()> {
        match *self {}
    }
}
