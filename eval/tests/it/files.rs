//! MOTChallenge file reading and writing.

use std::path::Path;

use crate::bx;
use crosswatch_eval::{EvalError, MotBox, read_mot, write_mot};

fn write_text(dir: &Path, name: &str, text: &str) -> std::path::PathBuf {
    let path = dir.join(name);
    std::fs::write(&path, text).expect("write test file");
    path
}

#[test]
fn round_trip() {
    let dir = tempfile::tempdir().expect("tempdir");
    let path = dir.path().join("pred.txt");
    let boxes = vec![
        MotBox {
            score: 0.25,
            ..bx(1, 3, 10.5, -2.25, 30.0, 60.125)
        },
        MotBox {
            score: 0.1, // not exactly representable: must still round-trip
            ..bx(2, -1, 0.1, 0.2, 0.30000000000000004, 1e-7)
        },
        bx(4_000_000_000, i64::MAX, 1e6, 0.0, 0.0, 0.0),
    ];
    write_mot(&path, &boxes).expect("write");
    let text = std::fs::read_to_string(&path).expect("read back");
    assert_eq!(
        text.lines().next(),
        Some("1,3,10.5,-2.25,30,60.125,0.25,-1,-1,-1")
    );
    assert_eq!(read_mot(&path).expect("read"), boxes);
}

#[test]
fn lenient_forms() {
    // 6 columns (conf defaults to 1), MOT17-style 9 columns with flag 0 (still
    // read, score 0), integral floats for frame/id, CRLF, blank lines, BOM,
    // spaces around fields.
    let dir = tempfile::tempdir().expect("tempdir");
    let path = write_text(
        dir.path(),
        "gt.txt",
        "\u{feff}1,1,912,484,97,109\r\n\n2.0, 3.0 , 1.5,2,3,4,0,7,1\n   \n3,-1,0,0,1,1,0.75,-1,-1,-1\n",
    );
    let boxes = read_mot(&path).expect("read");
    assert_eq!(
        boxes,
        vec![
            bx(1, 1, 912.0, 484.0, 97.0, 109.0),
            MotBox {
                score: 0.0,
                ..bx(2, 3, 1.5, 2.0, 3.0, 4.0)
            },
            MotBox {
                score: 0.75,
                ..bx(3, -1, 0.0, 0.0, 1.0, 1.0)
            },
        ]
    );
}

/// Reads a file whose line `bad_line` is bad and returns the error message
/// after checking that the error is a `Parse` error naming file and line.
fn parse_error(body: &str, bad_line: usize) -> String {
    let dir = tempfile::tempdir().expect("tempdir");
    let path = write_text(dir.path(), "bad.txt", body);
    let err = read_mot(&path).expect_err("malformed file must fail");
    let message = err.to_string();
    match &err {
        EvalError::Parse { path: p, line, .. } => {
            assert_eq!(p, &path);
            assert_eq!(*line, bad_line, "{message}");
        }
        other => panic!("expected Parse error, got {other:?}"),
    }
    let location = format!("{}:{bad_line}:", path.display());
    assert!(message.starts_with(&location), "{message}");
    message
}

#[test]
fn malformed_lines_name_file_and_line() {
    let ok = "1,1,0,0,10,10,1,-1,-1,-1\n";
    // Line 3 (after a blank line 2) has only 5 fields.
    let msg = parse_error(&format!("{ok}\n1,2,3,4,5\n{ok}"), 3);
    assert!(msg.contains("at least 6"), "{msg}");
    let msg = parse_error(&format!("{ok}1,1,0,0,NaN,10\n"), 2);
    assert!(msg.contains("width"), "{msg}");
    let msg = parse_error(&format!("{ok}{ok}1,1,0,0,10,-3\n"), 3);
    assert!(msg.contains("negative height"), "{msg}");
    let msg = parse_error("1,abc,0,0,10,10\n", 1);
    assert!(msg.contains("id"), "{msg}");
    let msg = parse_error(&format!("{ok}1.5,1,0,0,10,10\n"), 2);
    assert!(msg.contains("frame"), "{msg}");
    let msg = parse_error(&format!("{ok}-1,1,0,0,10,10\n"), 2);
    assert!(msg.contains("frame"), "{msg}");
    let msg = parse_error(&format!("{ok}1,1,inf,0,10,10\n"), 2);
    assert!(msg.contains("left"), "{msg}");
    let msg = parse_error(&format!("{ok}1,1,0,0,10,10,\n"), 2);
    assert!(msg.contains("conf"), "{msg}");
}

#[test]
fn missing_file_names_the_file() {
    let dir = tempfile::tempdir().expect("tempdir");
    let path = dir.path().join("does-not-exist.txt");
    let err = read_mot(&path).expect_err("missing file");
    assert!(matches!(err, EvalError::Open { .. }), "{err:?}");
    assert!(err.to_string().contains("does-not-exist.txt"), "{err}");
}

#[test]
fn writing_an_invalid_box_fails_before_creating_the_file() {
    let dir = tempfile::tempdir().expect("tempdir");
    let path = dir.path().join("out.txt");
    let boxes = [
        bx(1, 1, 0.0, 0.0, 1.0, 1.0),
        bx(2, 1, 0.0, 0.0, f64::NAN, 1.0),
    ];
    let err = write_mot(&path, &boxes).expect_err("NaN width");
    assert!(
        matches!(err, EvalError::InvalidBox { line: 2, .. }),
        "{err:?}"
    );
    assert!(err.to_string().contains("out.txt:2:"), "{err}");
    assert!(!path.exists());
}

#[test]
fn parse_mot_reads_text_like_read_mot() {
    let dir = tempfile::tempdir().unwrap();
    let text = "\u{feff}1,1,10,20,30,40\r\n\n2,1.0,11,21,30,40,0.5,-1,-1,-1\n";
    let path = write_text(dir.path(), "gt.txt", text);
    let from_file = crosswatch_eval::read_mot(&path).unwrap();
    assert_eq!(
        crosswatch_eval::parse_mot("gt.txt", text).unwrap(),
        from_file
    );
    assert_eq!(from_file.len(), 2);
    let message = crosswatch_eval::parse_mot("pred.txt", "1,1,10,20,30,40\n\n1,2,x,1,1,1\n")
        .unwrap_err()
        .to_string();
    assert!(message.contains("pred.txt:3"), "{message}");
}
