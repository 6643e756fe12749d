// Bindings of the active-set polish (polish.hpp), driven by wbik.qp.polish.
#include "bindings.hpp"
#include "polish.hpp"

namespace wbik::bindings {

using namespace nb::literals;

void bind_polish(nb::module_& m) {
  m.def(
      "polish",
      [](const Mat& H, const Vec& g, const Mat& C, const Vec& lo, const Vec& hi, const Vec& x0,
         const Vec& duals, double active_tol_first, double active_tol_second,
         double dual_active_rtol, double feas_tol, double kkt_rtol, VecOut& x_out) {
        const size_t n = H.shape(0), rows = C.shape(0);
        require(H.shape(1) == n && g.shape(0) == n && x0.shape(0) == n && x_out.shape(0) == n,
                "polish: H must be n x n, g, x0 and x_out of n entries");
        require(C.shape(1) == n, "polish: C must have n columns");
        require(duals.shape(0) == rows || duals.shape(0) == 0,
                "polish: duals must have one entry per row of C, or none");
        require(lo.shape(0) == rows && hi.shape(0) == rows,
                "polish: lo and hi must have one entry per row of C");
        const PolishTolerances tol{{active_tol_first, active_tol_second}, dual_active_rtol,
                                   feas_tol, kkt_rtol};
        Eigen::VectorXd x(static_cast<Eigen::Index>(n));
        const PolishCode code =
            polish(map(H), map(g), map(C), map(lo), map(hi), map(x0), map(duals), tol, x);
        if (code == PolishCode::kCertified) map(x_out) = x;
        return static_cast<int>(code);
      },
      "H"_a, "g"_a, "C"_a, "lo"_a, "hi"_a, "x0"_a, "duals"_a, "active_tol_first"_a,
      "active_tol_second"_a, "dual_active_rtol"_a, "feas_tol"_a, "kkt_rtol"_a,
      "x_out"_a.noconvert());
  m.attr("POLISH_CERTIFIED") = static_cast<int>(PolishCode::kCertified);
  m.attr("POLISH_REJECTED") = static_cast<int>(PolishCode::kRejected);
  m.attr("POLISH_UNDECIDED") = static_cast<int>(PolishCode::kUndecided);
}

}  // namespace wbik::bindings
