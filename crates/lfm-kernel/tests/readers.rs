//! The readers on the real CMU files (CRLF, three-digit exponents, frame numbers that do not
//! start at 1, an incomplete last frame) and a property test that arbitrary bytes never
//! panic any reader (CSV, ASF, AMC, model JSON).

#![allow(clippy::print_stderr)]

use crate::common;

use common::shared_dir;
use lfm_kernel::io::acclaim::{Skeleton, parse_amc};
use lfm_kernel::io::csv::parse_csv;
use lfm_kernel::io::parse_model;
use proptest::prelude::*;

fn skeleton(shared: &std::path::Path, subject: &str) -> Skeleton {
    let p = shared.join(format!("data/cmu/{subject}/{subject}.asf"));
    Skeleton::parse(&p.display().to_string(), &std::fs::read(&p).expect("read")).expect("asf")
}

fn motion(shared: &std::path::Path, rel: &str, skel: &Skeleton) -> lfm_kernel::io::acclaim::Motion {
    let p = shared.join("data/cmu").join(rel);
    parse_amc(rel, &std::fs::read(&p).expect("read"), skel).expect("amc")
}

#[test]
fn the_cmu_skeletons_have_62_channels_in_asf_order() {
    let Some(shared) = shared_dir() else { return };
    for subject in ["07", "35"] {
        let s = skeleton(&shared, subject);
        assert_eq!(s.n_channels(), 62, "{subject}");
        // 31 nodes: root + 30 bones, of which 28 have DOFs (lhipjoint, rhipjoint have none)
        assert_eq!(s.bones().len(), 31, "{subject}");
        assert_eq!(s.bones().iter().filter(|b| !b.dofs.is_empty()).count(), 29);
        let joints: Vec<String> = ["ltibia.rx", "rtibia.rx", "lradius.rx", "rradius.rx"]
            .map(String::from)
            .to_vec();
        let (idx, _) = s.resolve("asf", &joints).expect("thesis joints");
        // the thesis' column numbers (GPy's loader, ASF order)
        assert_eq!(idx, [9, 16, 43, 55]);
        let (idx, names) = s.resolve("asf", &["lclavicle".into()]).expect("bone");
        assert_eq!(names, ["lclavicle.ry", "lclavicle.rz"]);
        assert_eq!(idx.len(), 2);
    }
}

#[test]
fn real_amc_edge_cases() {
    let Some(shared) = shared_dir() else { return };
    let s07 = skeleton(&shared, "07");
    let s35 = skeleton(&shared, "35");
    // CRLF line endings
    let m = motion(&shared, "35/35_01.amc", &s35);
    assert_eq!((m.first_frame, m.n_frames()), (1, 358));
    assert!(m.warnings.is_empty());
    // the last frame (245) lacks `ltoes`: dropped with a warning
    let m = motion(&shared, "07/07_12.amc", &s07);
    assert_eq!(m.n_frames(), 244);
    assert_eq!(m.warnings.len(), 1);
    assert!(m.warnings[0].contains("last frame (245) is incomplete (missing ltoes)"));
    // frame numbers starting at 10: the same data as the full file from frame 10 on
    let full = motion(&shared, "07/07_03.amc", &s07);
    let trimmed = motion(&shared, "07/trimmed/07_03.amc", &s07);
    assert_eq!((full.first_frame, full.n_frames()), (1, 415));
    assert_eq!((trimmed.first_frame, trimmed.n_frames()), (10, 406));
    assert_eq!(trimmed.values, full.values[9 * 62..]);
    // three-digit exponents are read (07_01 has many)
    let m = motion(&shared, "07/07_01.amc", &s07);
    assert_eq!(m.n_frames(), 316);
    assert!(m.values.iter().any(|v| v.abs() > 0.0 && v.abs() < 1e-10));
    for rel in [
        "35/trimmed/35_08.amc",
        "35/trimmed/35_13.amc",
        "35/35_14.amc",
    ] {
        let m = motion(&shared, rel, &s35);
        assert!(m.n_frames() > 100, "{rel}");
    }
}

const ASF: &[u8] = b":root\n order TX TY TZ RX RY RZ\n:bonedata\n begin\n name knee\n dof rx\n end\n begin\n name hip\n dof ry rz\n end\n";

fn csv_like() -> impl Strategy<Value = Vec<u8>> {
    prop::collection::vec(
        prop::sample::select(vec![
            "a", "b", ",", "\n", "\r\n", "1", "-2.5", "e-014", "NaN", "inf", "\"", "sequence",
            "frame", "time", "state", "segment", " ", "0", "x",
        ]),
        0..80,
    )
    .prop_map(|v| v.concat().into_bytes())
}

fn amc_like() -> impl Strategy<Value = Vec<u8>> {
    prop::collection::vec(
        prop::sample::select(vec![
            "root",
            "knee",
            "hip",
            "foot",
            " ",
            "\n",
            "\r\n",
            "1",
            "2",
            "10",
            "-1.5",
            "3e-014",
            ":FULLY-SPECIFIED",
            "#",
            "x",
            "nan",
            "begin",
            "end",
            "name",
            "dof",
            "rx",
            ":root",
            "order",
            ":bonedata",
        ]),
        0..120,
    )
    .prop_map(|v| v.concat().into_bytes())
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(512))]

    #[test]
    fn arbitrary_bytes_never_panic_a_reader(bytes in prop::collection::vec(any::<u8>(), 0..512)) {
        let _ = parse_csv("f.csv", &bytes, None);
        let _ = parse_csv("f.csv", &bytes, Some(&["a".to_string()]));
        let _ = Skeleton::parse("f.asf", &bytes);
        let skel = Skeleton::parse("s.asf", ASF).expect("asf");
        let _ = parse_amc("f.amc", &bytes, &skel);
        let _ = parse_model("f.json", &bytes);
    }

    #[test]
    fn structured_garbage_never_panics_a_reader(csv in csv_like(), amc in amc_like()) {
        let _ = parse_csv("f.csv", &csv, None);
        let skel = Skeleton::parse("s.asf", ASF).expect("asf");
        if let Ok(m) = parse_amc("f.amc", &amc, &skel) {
            prop_assert_eq!(m.values.len(), m.n_frames() * 9);
        }
        if let Ok(s) = Skeleton::parse("f.asf", &amc) {
            let _ = parse_amc("f.amc", &amc, &s);
            let _ = s.resolve("f.asf", &["knee".to_string(), "hip.ry".to_string()]);
        }
        if let Ok(seqs) = parse_csv("f.csv", &csv, None) {
            for s in seqs {
                prop_assert_eq!(s.values.len(), s.n_frames() * s.outputs.len());
            }
        }
    }
}

#[test]
fn the_skeleton_is_found_beside_the_trial_or_in_its_parent_folder() {
    use lfm_kernel::io::find_asf;
    let tmp = tempfile::tempdir().expect("tempdir");
    let subject = tmp.path().join("35");
    let trimmed = subject.join("trimmed");
    std::fs::create_dir_all(&trimmed).unwrap();
    let asf = subject.join("35.asf");
    std::fs::write(&asf, "").unwrap();
    let amc = trimmed.join("35_02.amc");
    std::fs::write(&amc, "").unwrap();
    // from the parent folder
    assert_eq!(
        find_asf(&amc, None).unwrap().canonicalize().unwrap(),
        asf.canonicalize().unwrap()
    );
    // one beside the trial wins
    let own = trimmed.join("own.asf");
    std::fs::write(&own, "").unwrap();
    assert_eq!(find_asf(&amc, None).unwrap(), own);
    // several beside it: an error listing them, even with one in the parent
    std::fs::write(trimmed.join("other.asf"), "").unwrap();
    let e = find_asf(&amc, None).unwrap_err().to_string();
    assert!(
        e.contains("several ASF skeletons") && e.contains("own.asf"),
        "{e}"
    );
    // an explicit one is taken as given
    assert_eq!(find_asf(&amc, Some(&asf)).unwrap(), asf);
}
