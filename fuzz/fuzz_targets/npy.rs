//! Any bytes given to the `.npy` and `.npz` readers must give a value or an
//! error: never a panic, a hang or a huge allocation.
#![no_main]

use std::path::Path;

use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let _ = bodyport::model::npy::parse_npy(Path::new("fuzz.npy"), data);
    if let Ok(map) = bodyport::model::npy::parse_npz(Path::new("fuzz.npz"), data) {
        let _ = bodyport::model::BodyModel::from_arrays(&map);
    }
});
