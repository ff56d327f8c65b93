//! What a campaign flies: its description (the identity every shard carries in its manifest), its
//! keys, and the parsing of the command line's lists into them.

use std::path::{Path, PathBuf};

use heli_ekf::process::ProcessModel;
use serde::{Deserialize, Serialize};

use super::CampaignError;
use crate::airframe::Airframe;
use crate::compare::model_name;
use crate::scenario::Scenario;

/// Version of the manifest and result-file layout; shards of another layout are refused.
pub const FORMAT: u32 = 1;

/// The airframe name that stands for the family draw of each seed ([`Airframe::draw`]).
pub const DRAWN: &str = "drawn";

/// A scenario of the campaign and the simulated time it flies.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ScenarioEntry {
    /// Its command-line name.
    pub name: String,
    /// Simulated seconds.
    pub duration_s: f64,
}

/// An airframe of the campaign: the seed's draw from the family, or a configuration file's
/// `[airframe]` (as `fly --airframe FILE`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct AirframeEntry {
    /// `drawn`, or the file's name without its extension.
    pub name: String,
    /// FNV-1a 64 of the file's bytes, in hex (`None`: drawn). Shards on other machines may keep
    /// the file elsewhere; what must agree is its content.
    pub file_fnv1a64: Option<String>,
}

/// A campaign's identity: everything its flights depend on. Two shards belong to one campaign
/// exactly when their descriptions are equal.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Description {
    /// [`FORMAT`].
    pub format: u32,
    /// The simulator's version (its flights may change with it).
    pub heli_sim: String,
    /// Scenarios, in report order.
    pub scenarios: Vec<ScenarioEntry>,
    /// Seeds, in report order.
    pub seeds: Vec<u64>,
    /// Airframes, in report order.
    pub airframes: Vec<AirframeEntry>,
    /// Process models (`helicopter`, `kinematic`), in report order.
    pub models: Vec<String>,
    /// Link baud rate.
    pub baud: u32,
}

/// One flight of a campaign: indices into the description's lists, and the seed.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub struct Key {
    /// Index into [`Description::scenarios`].
    pub scenario: usize,
    /// Index into [`Description::airframes`].
    pub airframe: usize,
    /// Index into [`Description::models`].
    pub model: usize,
    /// The seed.
    pub seed: u64,
}

impl Description {
    /// Every key, in report order: scenario, airframe, model, then seed (the orders given).
    pub fn keys(&self) -> Vec<Key> {
        let mut keys = Vec::new();
        for scenario in 0..self.scenarios.len() {
            for airframe in 0..self.airframes.len() {
                for model in 0..self.models.len() {
                    for &seed in &self.seeds {
                        keys.push(Key {
                            scenario,
                            airframe,
                            model,
                            seed,
                        });
                    }
                }
            }
        }
        keys
    }

    /// `scenario/airframe/model/seed-N`: the key's name in manifests, errors and result paths.
    pub fn label(&self, key: &Key) -> String {
        format!(
            "{}/{}/{}/seed-{}",
            self.scenarios[key.scenario].name,
            self.airframes[key.airframe].name,
            self.models[key.model],
            key.seed
        )
    }

    /// The first field in which `other` differs, for the refusal to merge.
    pub fn first_difference(&self, other: &Self) -> Option<&'static str> {
        [
            ("format", self.format == other.format),
            ("heli_sim (version)", self.heli_sim == other.heli_sim),
            (
                "scenarios (or their durations)",
                self.scenarios == other.scenarios,
            ),
            ("seeds", self.seeds == other.seeds),
            (
                "airframes (names or file contents)",
                self.airframes == other.airframes,
            ),
            ("models", self.models == other.models),
            ("baud", self.baud == other.baud),
        ]
        .into_iter()
        .find(|(_, same)| !same)
        .map(|(name, _)| name)
    }
}

/// A campaign ready to fly: its description and what the flights need that the description only
/// names (the scenarios, models and loaded airframes).
#[derive(Debug, Clone)]
pub struct CampaignSpec {
    /// The identity.
    pub description: Description,
    /// The scenarios, as [`Description::scenarios`].
    pub scenarios: Vec<Scenario>,
    /// The airframes, as [`Description::airframes`] (`None`: the seed's draw).
    pub airframes: Vec<Option<Airframe>>,
    /// The models, as [`Description::models`].
    pub models: Vec<ProcessModel>,
}

/// The command line's lists, before parsing.
#[derive(Debug, Clone, Default)]
pub struct SpecArgs {
    /// `--scenarios a,b,…` (`None`: every scenario).
    pub scenarios: Option<String>,
    /// `--seeds A..B` or `A,B,C`.
    pub seeds: Option<String>,
    /// `--airframes drawn,FILE,…` (`None`: drawn).
    pub airframes: Option<String>,
    /// `--models helicopter,kinematic` (`None`: both).
    pub models: Option<String>,
    /// `--duration S` (`None`: each scenario's default).
    pub duration_s: Option<f64>,
    /// `--baud`.
    pub baud: u32,
}

fn bad(name: &'static str, given: &str, expected: impl Into<String>) -> CampaignError {
    CampaignError::Argument {
        name,
        given: given.to_owned(),
        expected: expected.into(),
    }
}

/// Splits a comma-separated list, refusing empty items and repeats (`name` for the error).
fn list<'a>(name: &'static str, text: &'a str) -> Result<Vec<&'a str>, CampaignError> {
    let items: Vec<&str> = text.split(',').map(str::trim).collect();
    if items.iter().any(|i| i.is_empty()) {
        return Err(bad(
            name,
            text,
            "a comma-separated list without empty items",
        ));
    }
    for (k, i) in items.iter().enumerate() {
        if items[..k].contains(i) {
            return Err(bad(name, text, format!("each item once ({i:?} repeats)")));
        }
    }
    Ok(items)
}

/// `A..B` (inclusive, at most 100 000 seeds) or `A,B,C` (each once).
pub fn parse_seeds(text: &str) -> Result<Vec<u64>, CampaignError> {
    let expected =
        "A..B (inclusive, A ≤ B, at most 100000 seeds) or a comma-separated list of seeds";
    let number = |s: &str| {
        s.trim()
            .parse::<u64>()
            .map_err(|_| bad("--seeds", text, expected))
    };
    match text.split_once("..") {
        Some((a, b)) => {
            let (a, b) = (number(a)?, number(b)?);
            if a > b || b - a >= 100_000 {
                return Err(bad("--seeds", text, expected));
            }
            Ok((a..=b).collect())
        }
        None => list("--seeds", text)?.into_iter().map(number).collect(),
    }
}

/// FNV-1a, 64 bits: a content fingerprint (not a defence against anyone forging a file).
pub fn fnv1a64(bytes: &[u8]) -> u64 {
    bytes.iter().fold(0xcbf2_9ce4_8422_2325, |h, b| {
        (h ^ u64::from(*b)).wrapping_mul(0x0000_0100_0000_01b3)
    })
}

fn airframe_file(path: &Path) -> Result<(AirframeEntry, Airframe), CampaignError> {
    let unreadable = |why: String| CampaignError::Airframe {
        path: path.to_owned(),
        why,
    };
    let bytes = std::fs::read(path).map_err(|e| unreadable(e.to_string()))?;
    let cfg = heli_config::load(path).map_err(|e| unreadable(e.to_string()))?;
    let name = path
        .file_stem()
        .and_then(|s| s.to_str())
        .filter(|s| {
            *s != DRAWN
                && !s.is_empty()
                && s.chars()
                    .all(|c| c.is_ascii_alphanumeric() || matches!(c, '-' | '_' | '.'))
        })
        .ok_or_else(|| {
            // The name goes into paths, CSV cells and keys.
            unreadable(format!(
                "the file's name (without extension) must be letters, digits, '-', '_' or '.', and not {DRAWN:?}"
            ))
        })?;
    Ok((
        AirframeEntry {
            name: name.to_owned(),
            file_fnv1a64: Some(format!("{:016x}", fnv1a64(&bytes))),
        },
        Airframe::file(cfg.ekf.params),
    ))
}

impl CampaignSpec {
    /// Parses and checks the command line's lists; loads the airframe files.
    pub fn from_args(args: &SpecArgs) -> Result<Self, CampaignError> {
        let seeds_text = args
            .seeds
            .as_deref()
            .ok_or_else(|| bad("--seeds", "(missing)", "A..B or a comma-separated list"))?;
        let seeds = parse_seeds(seeds_text)?;
        let known = || {
            let names: Vec<&str> = Scenario::ALL.iter().map(|s| s.name()).collect();
            format!("scenarios among {}", names.join(", "))
        };
        let scenarios: Vec<Scenario> = match &args.scenarios {
            None => Scenario::ALL.to_vec(),
            Some(text) => list("--scenarios", text)?
                .into_iter()
                .map(|n| Scenario::from_name(n).ok_or_else(|| bad("--scenarios", n, known())))
                .collect::<Result<_, _>>()?,
        };
        let models: Vec<ProcessModel> = match &args.models {
            None => vec![ProcessModel::Helicopter, ProcessModel::Kinematic],
            Some(text) => list("--models", text)?
                .into_iter()
                .map(|n| match n {
                    "helicopter" => Ok(ProcessModel::Helicopter),
                    "kinematic" => Ok(ProcessModel::Kinematic),
                    _ => Err(bad("--models", n, "helicopter or kinematic")),
                })
                .collect::<Result<_, _>>()?,
        };
        if let Some(d) = args.duration_s {
            if !(d.is_finite() && d > 0.0 && d <= 86_400.0) {
                return Err(bad(
                    "--duration",
                    &d.to_string(),
                    "simulated seconds, > 0 and ≤ 86400",
                ));
            }
        }
        let mut airframes = Vec::new();
        let mut entries: Vec<AirframeEntry> = Vec::new();
        for item in list("--airframes", args.airframes.as_deref().unwrap_or(DRAWN))? {
            let (entry, airframe) = match item {
                DRAWN => (
                    AirframeEntry {
                        name: DRAWN.into(),
                        file_fnv1a64: None,
                    },
                    None,
                ),
                path => {
                    let (e, a) = airframe_file(&PathBuf::from(path))?;
                    (e, Some(a))
                }
            };
            if entries.iter().any(|e| e.name == entry.name) {
                return Err(bad(
                    "--airframes",
                    item,
                    format!("files of distinct names (a second {:?})", entry.name),
                ));
            }
            entries.push(entry);
            airframes.push(airframe);
        }
        let description = Description {
            format: FORMAT,
            heli_sim: env!("CARGO_PKG_VERSION").into(),
            scenarios: scenarios
                .iter()
                .map(|s| ScenarioEntry {
                    name: s.name().into(),
                    duration_s: args.duration_s.unwrap_or(s.default_duration_s()),
                })
                .collect(),
            seeds,
            airframes: entries,
            models: models.iter().map(|m| model_name(*m).to_owned()).collect(),
            baud: args.baud,
        };
        Ok(Self {
            description,
            scenarios,
            airframes,
            models,
        })
    }
}

/// Shard `index` of `count` (`--shard K/N`, K from 0: Slurm's `--array=0-(N-1)`, Kubernetes'
/// `JOB_COMPLETION_INDEX`): the keys whose position in the campaign's key order is K modulo N.
/// Round robin, so each shard gets its share of every scenario (their lengths differ).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct Shard {
    /// K, 0 ≤ K < N.
    pub index: usize,
    /// N ≥ 1.
    pub count: usize,
}

impl Shard {
    /// The whole campaign.
    pub const ALL: Shard = Shard { index: 0, count: 1 };

    /// `K/N`.
    pub fn parse(text: &str) -> Result<Self, CampaignError> {
        let err = || {
            bad(
                "--shard",
                text,
                "K/N with 0 ≤ K < N (K counts from 0, as Slurm's --array=0-(N-1) and Kubernetes' JOB_COMPLETION_INDEX do)",
            )
        };
        let (k, n) = text.split_once('/').ok_or_else(err)?;
        let (index, count) = (
            k.trim().parse::<usize>().map_err(|_| err())?,
            n.trim().parse::<usize>().map_err(|_| err())?,
        );
        if count == 0 || index >= count {
            return Err(err());
        }
        Ok(Self { index, count })
    }

    /// This shard's keys, in key order.
    pub fn select(&self, keys: &[Key]) -> Vec<Key> {
        keys.iter()
            .enumerate()
            .filter(|(i, _)| i % self.count == self.index)
            .map(|(_, k)| *k)
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn args(seeds: &str) -> SpecArgs {
        SpecArgs {
            seeds: Some(seeds.into()),
            baud: 230_400,
            ..SpecArgs::default()
        }
    }

    fn argument_name(e: CampaignError) -> &'static str {
        match e {
            CampaignError::Argument { name, .. } => name,
            other => panic!("not an argument error: {other}"),
        }
    }

    #[test]
    fn seeds_are_a_range_or_a_list_and_bad_ones_name_the_argument() {
        assert_eq!(parse_seeds("3..6").unwrap(), vec![3, 4, 5, 6]);
        assert_eq!(parse_seeds("9, 2,5").unwrap(), vec![9, 2, 5]);
        for text in ["6..3", "a..4", "1..", "", "1,,2", "1,1", "0..100000", "-1"] {
            assert_eq!(
                argument_name(parse_seeds(text).unwrap_err()),
                "--seeds",
                "{text}"
            );
        }
    }

    #[test]
    fn shards_count_from_zero_and_partition_the_keys() {
        for text in ["2/2", "0/0", "1", "a/2", "1/-2", "/3"] {
            assert_eq!(
                argument_name(Shard::parse(text).unwrap_err()),
                "--shard",
                "{text}"
            );
        }
        let spec = CampaignSpec::from_args(&SpecArgs {
            scenarios: Some("hover,forward".into()),
            ..args("1..5")
        })
        .unwrap();
        let keys = spec.description.keys();
        assert_eq!(keys.len(), 2 * 2 * 5);
        for n in 1..=4 {
            let mut union: Vec<Key> = (0..n)
                .flat_map(|k| Shard::parse(&format!("{k}/{n}")).unwrap().select(&keys))
                .collect();
            union.sort();
            assert_eq!(union, keys, "{n} shards: each key exactly once");
        }
    }

    #[test]
    fn unknown_scenarios_models_and_unreadable_airframes_are_refused() {
        let e = CampaignSpec::from_args(&SpecArgs {
            scenarios: Some("hover,hovr".into()),
            ..args("1")
        })
        .unwrap_err();
        assert!(
            e.to_string().contains("--scenarios") && e.to_string().contains("\"hovr\""),
            "{e}"
        );
        let e = CampaignSpec::from_args(&SpecArgs {
            models: Some("ekf".into()),
            ..args("1")
        })
        .unwrap_err();
        assert_eq!(argument_name(e), "--models");
        let e = CampaignSpec::from_args(&SpecArgs {
            airframes: Some("drawn,/nonexistent/x.toml".into()),
            ..args("1")
        })
        .unwrap_err();
        assert!(
            matches!(&e, CampaignError::Airframe { path, .. } if path == Path::new("/nonexistent/x.toml")),
            "{e}"
        );
        assert!(e.to_string().contains("--airframes"), "{e}");
        // A readable file whose name cannot be a path component or a CSV cell.
        let odd = std::env::temp_dir().join(format!("heli {}.toml", std::process::id()));
        let shipped = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../config/paper-heli.toml");
        std::fs::copy(&shipped, &odd).unwrap();
        let e = CampaignSpec::from_args(&SpecArgs {
            airframes: Some(odd.display().to_string()),
            ..args("1")
        })
        .unwrap_err();
        let _ = std::fs::remove_file(&odd);
        assert!(e.to_string().contains("must be letters, digits"), "{e}");
        let e = CampaignSpec::from_args(&SpecArgs {
            duration_s: Some(-1.0),
            ..args("1")
        })
        .unwrap_err();
        assert_eq!(argument_name(e), "--duration");
    }

    #[test]
    fn an_airframe_file_enters_the_identity_by_its_content() {
        let shipped = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../config/paper-heli.toml");
        let spec = CampaignSpec::from_args(&SpecArgs {
            airframes: Some(format!("drawn,{}", shipped.display())),
            ..args("1,2")
        })
        .unwrap();
        let d = &spec.description;
        assert_eq!(d.airframes[0].name, "drawn");
        assert_eq!(d.airframes[1].name, "paper-heli");
        let bytes = std::fs::read(&shipped).unwrap();
        assert_eq!(
            d.airframes[1].file_fnv1a64.as_deref(),
            Some(format!("{:016x}", fnv1a64(&bytes)).as_str())
        );
        assert!(spec.airframes[0].is_none() && spec.airframes[1].is_some());
        assert_eq!(d.label(&d.keys()[0]), "hover/drawn/helicopter/seed-1");
        assert_eq!(d.keys().len(), 7 * 2 * 2 * 2);
        let mut other = d.clone();
        other.airframes[1].file_fnv1a64 = Some("0".into());
        assert_eq!(
            d.first_difference(&other),
            Some("airframes (names or file contents)")
        );
    }
}
