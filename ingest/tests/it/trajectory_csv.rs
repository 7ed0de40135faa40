//! The trajectory CSV parser on bytes (the entry point of the `trajectory_csv` fuzz
//! target): hostile inputs give clean errors naming the file.

use std::path::Path;

use crosswatch_ingest::trajectory_csv::parse_trajectory_csv;

#[test]
fn parses_bytes_and_rejects_hostile_inputs_cleanly() {
    let name = Path::new("bytes.csv");
    let tracks = parse_trajectory_csv(
        name,
        b"track_id,class,t,x,y\n1,pedestrian,0,1,2\n1,pedestrian,0.5,1,3\n",
        10.0,
    )
    .unwrap();
    assert_eq!(tracks.len(), 1);
    assert_eq!(tracks[0].points[1].t_s, 10.5);
    let hostile: [&[u8]; 7] = [
        b"",
        b"\xff\xfe\x00",
        b"track_id,class,t,x,y\n",
        b"track_id,class,t,x,y\n1,pedestrian,1e309,0,0\n",
        b"track_id,class,t,x,y\n1,pedestrian,\"0\n",
        b"track_id,class,t,x,y\n1,\xe9,0,0,0\n",
        b"t,t,t,t,t\n1,1,1,1,1\n",
    ];
    for bytes in hostile {
        let message = parse_trajectory_csv(name, bytes, 0.0)
            .expect_err("hostile input is rejected")
            .to_string();
        assert!(message.contains("bytes.csv"), "{message}");
    }
}
