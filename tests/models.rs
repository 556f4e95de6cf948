//! The encoders have torchvision's architecture: parameter counts, names and shapes.

use ria::models::{MobileNetV2, MobileNetV2Config, ResNet, ResNetConfig};
use ria::params::ParamStore;
use ria::rng::Rng;

#[test]
fn resnet50_has_torchvisions_parameter_count() {
    let mut store = ParamStore::<f32>::new();
    ResNet::new(&mut store, "encoder", ResNetConfig::RESNET50, &mut Rng::new(0));
    // torchvision.models.resnet50(): 25,557,032 parameters, of which fc holds 2048·1000 + 1000.
    assert_eq!(store.parameter_count(), 25_557_032 - 2_049_000);
    assert_eq!(store.parameter_count(), 23_508_032);
}

#[test]
fn mobilenet_v2_has_torchvisions_parameter_count() {
    let mut store = ParamStore::<f32>::new();
    MobileNetV2::new(&mut store, "encoder", MobileNetV2Config::STANDARD, &mut Rng::new(0));
    // torchvision.models.mobilenet_v2(): 3,504,872 parameters, of which classifier.1 holds 1280·1000 + 1000.
    assert_eq!(store.parameter_count(), 3_504_872 - 1_281_000);
}
