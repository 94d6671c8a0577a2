//! A short training run on the GALLOP horse: the loss must fall below a
//! stated value within two epochs (minutes, not more, in a debug build).

mod common;

use cosma::gallop::{Gallop, Split};
use cosma::model::train::{LrSchedule, TrainConfig, Trainer};
use cosma::model::ModelConfig;
use cosma::semireg::{PaddedLayout, Rotation};

#[test]
fn two_epochs_on_the_horse_lower_the_loss() {
    let Some(dir) = common::gallop_dir("two_epochs_on_the_horse_lower_the_loss") else { return };
    let horse = Gallop::load_components(&dir, &["horse"]).unwrap();
    let nodes = PaddedLayout::new(4).network_map().len();
    // Horse only: steps 0..34 train (3,910 patches), 34..48 validate.
    let (train, val) = horse.protocol_data(&[Rotation::ALL[0]], nodes, &Split::default()).unwrap();
    assert_eq!((train.len(), val.len()), (115 * 34, 115 * 14));
    let config = TrainConfig {
        epochs: 2,
        lr: 2e-3,
        batch: 50,
        seed: 1,
        schedule: LrSchedule::Constant,
        threads: 1,
        shuffle: true,
    };
    let mut t = Trainer::new(ModelConfig::default(), config).unwrap();
    let before = t.evaluate(&val).unwrap();
    let first = t.epoch(&train, &val, |_, _, _| {}).unwrap();
    let second = t.epoch(&train, &val, |_, _, _| {}).unwrap();
    eprintln!("validation loss: {before:.3e} -> {:.3e} -> {:.3e}", first.val_loss, second.val_loss);
    assert!(second.val_loss < 0.5 * before, "validation loss {before:.3e} -> {:.3e}", second.val_loss);
    assert!(second.val_loss < STATED, "validation loss {:.3e} is not below {STATED:.1e}", second.val_loss);
}

/// The stated bound on the surface-aware validation loss after two epochs.
const STATED: f64 = 1.0e-4;
