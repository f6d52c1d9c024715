//! The BVH reader on arbitrary text: an error naming a line, never a panic.
#![no_main]
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    if let Ok(text) = std::str::from_utf8(data) {
        if let Ok(b) = retempo_core::mocap::bvh::parse(text) {
            let _ = retempo_core::mocap::bvh::rotations(&b);
        }
    }
});
