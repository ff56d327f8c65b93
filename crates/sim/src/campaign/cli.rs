//! The `heli-sim campaign` command line: a run (`--shard` for one shard of a job array) or
//! `campaign merge DIR... --out DIR`.

use std::fmt::Write as _;
use std::io::IsTerminal;
use std::path::PathBuf;

use super::{merge, run, CampaignError, CampaignSpec, RunOptions, Shard, SpecArgs};

/// `heli-sim campaign`.
#[derive(Debug, clap::Args)]
#[command(args_conflicts_with_subcommands = true, subcommand_negates_reqs = true)]
pub struct CampaignArgs {
    /// `merge`: combine shards into the campaign's report.
    #[command(subcommand)]
    pub command: Option<CampaignCommand>,
    /// Scenarios, comma-separated (default: every one).
    #[arg(long)]
    pub scenarios: Option<String>,
    /// Seeds: A..B (inclusive) or A,B,C.
    #[arg(long)]
    pub seeds: Option<String>,
    /// Airframes, comma-separated: `drawn` (each seed's draw from the family, the default) or
    /// configuration files whose [airframe] to fly (as `fly --airframe FILE`).
    #[arg(long)]
    pub airframes: Option<String>,
    /// Process models, comma-separated (default: helicopter,kinematic).
    #[arg(long)]
    pub models: Option<String>,
    /// Simulated seconds of every flight (default: each scenario's).
    #[arg(long)]
    pub duration: Option<f64>,
    /// Link baud rate.
    #[arg(long, default_value_t = 230_400)]
    pub baud: u32,
    /// Worker threads (default: one per core).
    #[arg(long, value_parser = clap::value_parser!(u64).range(1..=4096))]
    pub threads: Option<u64>,
    /// Run shard K of N only (K from 0: `--shard $SLURM_ARRAY_TASK_ID/N` with `--array=0-(N-1)`,
    /// `--shard $JOB_COMPLETION_INDEX/N`); merge the shards' directories with `campaign merge`.
    #[arg(long)]
    pub shard: Option<String>,
    /// Keep every flight's own outputs (CSV, captures, plots) under OUT/flights/.
    #[arg(long)]
    pub keep_flights: bool,
    /// Output directory.
    #[arg(long)]
    pub out: Option<PathBuf>,
}

/// `heli-sim campaign merge`.
#[derive(Debug, clap::Subcommand)]
pub enum CampaignCommand {
    /// Combine shards (each a `campaign --shard K/N` output directory) into the report one run of
    /// the whole campaign writes; refuses shards of different campaigns, a flight in two shards or
    /// in none.
    Merge {
        /// The shards' output directories.
        #[arg(required = true)]
        dirs: Vec<PathBuf>,
        /// Output directory of the merged campaign.
        #[arg(long)]
        out: PathBuf,
    },
}

/// Runs the command; returns what to print.
pub fn main(args: CampaignArgs) -> Result<String, CampaignError> {
    if let Some(CampaignCommand::Merge { dirs, out }) = args.command {
        let m = merge(&dirs, &out)?;
        let mut text = m.report_md;
        let _ = write!(
            text,
            "merged {} shards: {} flights, {} failed, into {}",
            dirs.len(),
            m.flights,
            m.failed,
            out.display()
        );
        if let Some(p) = m.per_core {
            let _ = write!(
                text,
                "\nthroughput of the shards: {p:.1} simulated s per wall s per core"
            );
        }
        return Ok(text);
    }
    let spec = CampaignSpec::from_args(&SpecArgs {
        scenarios: args.scenarios,
        seeds: args.seeds,
        airframes: args.airframes,
        models: args.models,
        duration_s: args.duration,
        baud: args.baud,
    })?;
    let out = args.out.ok_or(CampaignError::Argument {
        name: "--out",
        given: "(missing)".into(),
        expected: "an output directory".into(),
    })?;
    let shard = match args.shard {
        None => Shard::ALL,
        Some(text) => Shard::parse(&text)?,
    };
    let summary = run(
        &spec,
        &RunOptions {
            shard,
            threads: args.threads.map(|n| n as usize),
            out_dir: out.clone(),
            keep_flights: args.keep_flights,
            progress: std::io::stderr().is_terminal(),
        },
    )?;
    let mut text = summary.report_md.clone().unwrap_or_default();
    let _ = write!(
        text,
        "shard {}/{}: {} flights, {} failed, {:.0} simulated s in {:.1} s wall on {} threads: \
         {:.1} simulated s per wall s, {:.1} per core{} ({})",
        shard.index,
        shard.count,
        summary.flights,
        summary.failed,
        summary.simulated_s,
        summary.wall_s,
        summary.threads,
        summary.simulated_s / summary.wall_s,
        summary.per_core(),
        summary.cpu_s.map_or(String::new(), |c| format!(
            ", {:.1} per CPU second of the flights",
            summary.simulated_s / c
        )),
        out.join(super::THROUGHPUT).display()
    );
    if shard.count > 1 {
        let _ = write!(
            text,
            "\nshard results in {}: combine with `heli-sim campaign merge DIR... --out DIR`",
            out.display()
        );
    }
    Ok(text)
}
