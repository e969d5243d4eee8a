//! Any bytes given to the `.pkl` reader must give a value or an error:
//! never a panic, a hang, a stack overflow or a huge allocation.
#![no_main]

use std::path::Path;

use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let path = Path::new("fuzz.pkl");
    if let Ok(map) = bodyport::model::pkl::pkl_from_bytes(path, data) {
        // Whatever the reader accepts must also be safe to build a model from.
        let _ = bodyport::model::BodyModel::from_arrays(&map);
    }
});
