//! `grifdata synth --out DIR`.

use anyhow::{Context, bail};
use grifdata_sim::skills::SKILLS;
use grifdata_sim::world::{BLOCKS_SCENES, SCENES, blocks_kinds, object_kinds, scene};
use grifdata_sim::{SynthOptions, synth};

use super::thousands;
use crate::cli::SynthArgs;
use crate::exit::Outcome;
use crate::{output, progress};

fn parse_size(text: &str) -> anyhow::Result<(usize, usize)> {
    let (w, h) = text
        .split_once(['x', 'X'])
        .with_context(|| format!("--image-size {text:?}: expected WxH, e.g. 640x480"))?;
    let parse = |s: &str| -> anyhow::Result<usize> {
        s.trim()
            .parse()
            .with_context(|| format!("--image-size {text:?}: expected WxH, e.g. 640x480"))
    };
    Ok((parse(w)?, parse(h)?))
}

/// `--list-scenes`: the suite's scenes (numbered within the suite) and what they hold.
fn list_scenes(suite: crate::cli::SuiteArg) {
    if suite == crate::cli::SuiteArg::Blocks {
        let kinds: Vec<String> = blocks_kinds()
            .iter()
            .map(grifdata_sim::world::ObjectKind::name)
            .collect();
        output::data_line(&format!(
            "{BLOCKS_SCENES} scenes of the blocks suite (bare tables), {} object kinds: {}",
            kinds.len(),
            kinds.join(", ")
        ));
        for k in 0..BLOCKS_SCENES {
            output::data_line(&format!("  {k:>2} {}", scene(SCENES + k).id));
        }
        return;
    }
    output::data_line(&format!(
        "{SCENES} scenes, {} object kinds:",
        object_kinds().len()
    ));
    for i in 0..SCENES {
        let s = scene(i);
        let fixtures: Vec<&str> = s.fixtures.iter().map(|f| f.kind.noun()).collect();
        output::data_line(&format!("  {i:>2} {:<12} {}", s.id, fixtures.join(", ")));
    }
}

pub fn run(args: &SynthArgs, quiet: bool) -> anyhow::Result<Outcome> {
    if args.list_skills {
        output::data_line(&format!("{} skills:", SKILLS.len()));
        for skill in SKILLS {
            output::data_line(&format!(
                "  {:<14} e.g. \"{}\"",
                skill.name(),
                skill.example()
            ));
        }
        return Ok(Outcome::Clean);
    }
    if args.list_scenes {
        list_scenes(args.suite);
        return Ok(Outcome::Clean);
    }
    let Some(out) = &args.out else {
        bail!("--out DIR is required");
    };
    let (width, height) = parse_size(&args.image_size)?;
    if out.exists() {
        let non_empty = std::fs::read_dir(out)
            .with_context(|| format!("cannot read {}", out.display()))?
            .next()
            .is_some();
        if non_empty && !args.force {
            bail!(
                "{} exists and is not empty; choose another --out or pass --force to replace it",
                out.display()
            );
        }
    }
    let mut options = SynthOptions::new(out, args.episodes);
    options.seed = args.seed;
    options.labeled_fraction = args.labeled_fraction;
    options.width = width;
    options.height = height;
    options.camera_hz = args.camera_hz;
    options.filter =
        grifdata_sim::TaskFilter::from_names(args.suite.suite(), &args.scenes, &args.skills)?;
    // Written into a staging sibling and renamed, so a failed run leaves --out as it was.
    let staging = out.with_file_name(format!(
        ".{}.grif-synth-tmp",
        out.file_name()
            .map_or_else(|| "synth".into(), |n| n.to_string_lossy().into_owned())
    ));
    if staging.exists() {
        std::fs::remove_dir_all(&staging)
            .with_context(|| format!("cannot remove {}", staging.display()))?;
    }
    std::fs::create_dir_all(&staging)
        .with_context(|| format!("cannot create {}", staging.display()))?;
    options.out.clone_from(&staging);
    let bar = progress::Bar::new("episodes", quiet);
    let started = std::time::Instant::now();
    let facts = match synth(&options, &bar) {
        Ok(f) => f,
        Err(e) => {
            let _ = std::fs::remove_dir_all(&staging);
            return Err(e.into());
        }
    };
    bar.finish();
    if out.exists() {
        std::fs::remove_dir_all(out)
            .with_context(|| format!("cannot replace {}", out.display()))?;
    }
    std::fs::rename(&staging, out)
        .with_context(|| format!("cannot move the output into {}", out.display()))?;
    let secs = started.elapsed().as_secs_f64();
    let mcap = facts.iter().filter(|f| f.format == "mcap").count();
    let labeled = facts.iter().filter(|f| f.instruction.is_some()).count();
    let play = facts.iter().filter(|f| f.policy == "play").count();
    let frames: usize = facts.iter().map(|f| f.camera_frames).sum();
    let scenes: std::collections::BTreeSet<&str> = facts.iter().map(|f| f.scene.as_str()).collect();
    let skills: std::collections::BTreeSet<&str> = facts.iter().filter_map(|f| f.skill).collect();
    output::note(&format!(
        "wrote {} episodes to {} in {secs:.1} s: {mcap} teleop MCAP logs ({play} of them play) in mcap/, {} scripted BridgeData trajectories in bridge_raw/; {labeled} labeled; {} camera frames {width}x{height}; {} scenes, {} skills",
        facts.len(),
        out.display(),
        facts.len() - mcap,
        thousands(frames as u64),
        scenes.len(),
        skills.len(),
    ));
    output::note(&format!(
        "next: grifdata ingest {} --out DATASET",
        out.display()
    ));
    Ok(Outcome::Clean)
}
