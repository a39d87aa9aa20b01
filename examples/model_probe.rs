//! Research: static curves of a saved model (NN1, NN2∘NN1, polynomial).
use fes_ilc::model::hammerstein::HammersteinModel;
fn main() {
    let path = std::env::args().nth(1).expect("model file");
    let m = HammersteinModel::load(&path).unwrap();
    println!(
        "u_max {} lad {:?} dc {}",
        m.u_max_us,
        m.lad(),
        m.lad().dc_gain()
    );
    for u in (0..=800).step_by(50) {
        let seq = vec![u as f64; 10];
        let w = m.irc(&seq)[9];
        let back = m.inverse_irc(&[w; 10])[9];
        let pw = m.poly_irc(&seq)[9];
        let pback = m.poly_inverse(&[pw; 10])[9];
        println!("u {u:4} nn1 {w:8.4} nn2(nn1) {back:8.1}  poly {pw:8.4} inv {pback:8.1}");
    }
}
