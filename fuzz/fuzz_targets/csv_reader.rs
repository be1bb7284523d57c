//! Fuzzes the trajectory CSV reader: any bytes give sequences or an error, never a panic, and
//! what it returns is consistent.

#![no_main]

use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    for selection in [None, Some(vec!["a".to_string(), "y0".to_string()])] {
        if let Ok(seqs) = lfm_kernel::io::csv::parse_csv("fuzz.csv", data, selection.as_deref()) {
            for s in seqs {
                assert_eq!(s.values.len(), s.n_frames() * s.outputs.len());
                assert!(s.values.iter().all(|v| v.is_finite()));
                if let Some(t) = &s.times {
                    assert_eq!(t.len(), s.n_frames());
                    let _ = lfm_kernel::io::check_uniform("fuzz.csv", t, &s.frame_lines);
                    if let Ok(r) = lfm_kernel::io::resample(&s.values, s.outputs.len(), t, 7.0) {
                        assert_eq!(r.len() % s.outputs.len(), 0);
                        assert!(r.iter().all(|v| v.is_finite()));
                    }
                }
            }
        }
    }
});
