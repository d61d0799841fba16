//! `tcdepth import`: clap arguments for [`crate::train::import`].

use std::path::PathBuf;

use clap::{ArgGroup, Args};

use crate::error::Result;
use crate::train::import::{ImportSummary, Source, import};

const EXAMPLES: &str = "\
Examples:
  # the authors' TC-Depth release (encoder.pth, depth.pth, ref_depth.pth, spa_temp.pth,
  # pose_encoder.pth, pose.pth), then depth for a video folder
  tcdepth import --tc-depth weights/tc_depth --out runs/tc_official
  tcdepth predict --checkpoint runs/tc_official --folder my_video/ --out pred/

  # with its Monodepth2 teacher (encoder.pth, depth.pth), so that training can continue from it
  tcdepth import --tc-depth weights/tc_depth --teacher weights/mono_640x192 --out runs/tc_official

  # Monodepth2 (encoder.pth, depth.pth, pose_encoder.pth, pose.pth) as a baseline checkpoint
  tcdepth import --monodepth2 weights/mono_640x192 --out runs/md2_official

Writes what `tcdepth train --out` writes: checkpoint.safetensors, options.json and
weights_0/<component>.safetensors (the file and tensor names of tools/convert_pth.py). The input
size comes from encoder.pth's height/width; the remaining options are the reference defaults.
Nothing in a .pth file is executed: only a state dict's pickle opcodes and the globals of
tensors and storages are accepted.";

/// `tcdepth import`: official `.pth` checkpoints → a tcdepth checkpoint folder.
#[derive(Args, Debug, Clone)]
#[command(after_help = EXAMPLES)]
#[command(group(ArgGroup::new("source").required(true).args(["tc_depth", "monodepth2"])))]
pub struct ImportArgs {
    /// Folder with the TC-Depth files encoder.pth, depth.pth, ref_depth.pth, spa_temp.pth,
    /// pose_encoder.pth and pose.pth.
    #[arg(long, value_name = "DIR")]
    pub tc_depth: Option<PathBuf>,
    /// Folder with the Monodepth2 files encoder.pth, depth.pth, pose_encoder.pth and pose.pth.
    #[arg(long, value_name = "DIR")]
    pub monodepth2: Option<PathBuf>,
    /// With --tc-depth: a Monodepth2 folder (encoder.pth, depth.pth) imported as the teacher.
    #[arg(long, value_name = "DIR", requires = "tc_depth")]
    pub teacher: Option<PathBuf>,
    /// Output folder (a run folder that predict / eval / tcm --checkpoint read).
    #[arg(long, value_name = "DIR")]
    pub out: PathBuf,
}

impl ImportArgs {
    /// Runs the import.
    ///
    /// # Errors
    /// As [`import`].
    pub fn run(&self) -> Result<ImportSummary> {
        let source = match (&self.tc_depth, &self.monodepth2) {
            (Some(d), _) => Source::TcDepth(d.clone()),
            (None, Some(d)) => Source::Monodepth2(d.clone()),
            (None, None) => unreachable!("clap requires --tc-depth or --monodepth2"),
        };
        import(&source, self.teacher.as_deref(), &self.out)
    }
}
