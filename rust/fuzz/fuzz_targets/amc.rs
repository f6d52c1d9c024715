//! The AMC reader (one pass and split in two) on arbitrary text against a
//! small fixed skeleton: the same result or error both ways, never a panic.
#![no_main]
use libfuzzer_sys::fuzz_target;
use retempo_core::mocap::{amc, asf};
use std::sync::OnceLock;

const ASF: &str = ":version 1.10
:name fuzz
:units
  mass 1.0
  length 1.0
  angle deg
:root
  order TX TY TZ RX RY RZ
  axis XYZ
  position 0 0 0
  orientation 0 0 0
:bonedata
  begin
    id 1
    name lfemur
    direction 0 -1 0
    length 1
    axis 0 0 20 XYZ
    dof rx ry rz
    limits (-160.0 20.0)
           (-70.0 70.0)
           (-60.0 70.0)
  end
  begin
    id 2
    name ltibia
    direction 0 -1 0
    length 1
    axis 0 0 20 XYZ
    dof rx
    limits (-10.0 170.0)
  end
:hierarchy
  begin
    root lfemur
    lfemur ltibia
  end
";

fn skeleton() -> &'static asf::Skeleton {
    static S: OnceLock<asf::Skeleton> = OnceLock::new();
    S.get_or_init(|| asf::parse(ASF).expect("the fuzz skeleton parses"))
}

fuzz_target!(|data: &[u8]| {
    if let Ok(text) = std::str::from_utf8(data) {
        let one = amc::parse(text, skeleton());
        let two = amc::parse_split(text, skeleton(), 1);
        assert_eq!(one.is_ok(), two.is_ok());
        if let (Err(a), Err(b)) = (&one, &two) {
            assert_eq!(a.line, b.line);
        }
    }
});
