//! Fuzzes the ASF and AMC readers: the input is split at the first NUL byte into an ASF
//! skeleton and an AMC motion (an AMC after a fixed skeleton too).

#![no_main]

use lfm_kernel::io::acclaim::{Skeleton, parse_amc};
use libfuzzer_sys::fuzz_target;

const ASF: &[u8] = b":root\n order TX TY TZ RX RY RZ\n:bonedata\n begin\n name knee\n dof rx\n end\n begin\n name hip\n dof ry rz\n end\n";

fuzz_target!(|data: &[u8]| {
    let fixed = Skeleton::parse("fixed.asf", ASF).expect("the fixed skeleton parses");
    if let Ok(m) = parse_amc("fuzz.amc", data, &fixed) {
        assert_eq!(m.values.len(), m.n_frames() * fixed.n_channels());
    }
    let (asf, amc) = match data.iter().position(|&b| b == 0) {
        Some(i) => (&data[..i], &data[i + 1..]),
        None => (data, &b""[..]),
    };
    if let Ok(skel) = Skeleton::parse("fuzz.asf", asf) {
        let _ = skel.resolve("fuzz.asf", &["root".into(), "knee.rx".into(), "hip".into()]);
        if let Ok(m) = parse_amc("fuzz.amc", amc, &skel) {
            assert_eq!(m.values.len(), m.n_frames() * skel.n_channels());
        }
    }
});
