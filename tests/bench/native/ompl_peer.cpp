// Native OMPL peer for the planner bench: the Table 4.1 world with an exact C++ circle checker.
//
// Usage: ompl_peer WORLD_FILE, then one query per stdin line: `PLANNER SEED BUDGET_S`
// (PLANNER: rrtconnect | rrtstar | informed_rrtstar | bitstar). Each answer is one stdout line
// of `key=value` pairs: solved, first_ms (time to the first exact solution), first_cost (m),
// iterations, and cost_<ms> for each snapshot time (the best cost the planner held then, m).
//
// WORLD_FILE: `size margin n`, then n lines `cx cy r` (metres). The state space is [0, size]²,
// start (1, 1), goal (size-1, size-1); a point is valid when |p - c| > r + margin for every
// circle, a motion when the whole segment is (exact segment-to-centre distance). Circles are
// kept in a uniform grid (a spatial hash), each registered in every cell its inflated
// bounding box touches, and a segment visits only the cells it crosses: the same index and
// the same predicate as footpath's `CircleIndex`, so both sides solve the same problem.
#include <ompl/base/MotionValidator.h>
#include <ompl/base/StateValidityChecker.h>
#include <ompl/base/objectives/PathLengthOptimizationObjective.h>
#include <ompl/base/spaces/RealVectorStateSpace.h>
#include <ompl/geometric/SimpleSetup.h>
#include <ompl/geometric/planners/informedtrees/BITstar.h>
#include <ompl/geometric/planners/rrt/InformedRRTstar.h>
#include <ompl/geometric/planners/rrt/RRTConnect.h>
#include <ompl/geometric/planners/rrt/RRTstar.h>
#include <ompl/util/Console.h>
#include <ompl/util/RandomNumbers.h>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <fstream>
#include <iostream>
#include <limits>
#include <memory>
#include <sstream>
#include <string>
#include <vector>

namespace ob = ompl::base;
namespace og = ompl::geometric;
using Clock = std::chrono::steady_clock;

struct CircleGrid {
    std::vector<double> cx, cy, r2;  // centres and (r + margin)², m and m²
    std::vector<int> first, items;   // CSR: cell k holds items[first[k] .. first[k+1])
    double x0 = 0, y0 = 0, cell = 1;
    int nx = 1, ny = 1;

    void build(double size, double margin, const std::vector<double> &x, const std::vector<double> &y,
               const std::vector<double> &r) {
        std::vector<double> inflated(r.size());
        for (size_t i = 0; i < r.size(); ++i) inflated[i] = r[i] + margin;
        std::vector<double> sorted = inflated;
        std::nth_element(sorted.begin(), sorted.begin() + sorted.size() / 2, sorted.end());
        double typical = sorted.empty() ? 1.0 : sorted[sorted.size() / 2];
        cell = std::max({2.0 * typical, size / 256.0, 1e-3});  // as CircleIndex does
        nx = ny = std::max(1, (int)std::ceil(size / cell));
        std::vector<std::vector<int>> cells(nx * ny);
        for (size_t i = 0; i < r.size(); ++i) {
            cx.push_back(x[i]);
            cy.push_back(y[i]);
            r2.push_back(inflated[i] * inflated[i]);
            int ix0 = clampx((int)std::floor((x[i] - inflated[i] - x0) / cell));
            int ix1 = clampx((int)std::floor((x[i] + inflated[i] - x0) / cell));
            int iy0 = clampy((int)std::floor((y[i] - inflated[i] - y0) / cell));
            int iy1 = clampy((int)std::floor((y[i] + inflated[i] - y0) / cell));
            for (int iy = iy0; iy <= iy1; ++iy)
                for (int ix = ix0; ix <= ix1; ++ix) cells[iy * nx + ix].push_back((int)i);
        }
        first.assign(1, 0);
        for (auto &c : cells) {
            items.insert(items.end(), c.begin(), c.end());
            first.push_back((int)items.size());
        }
    }
    int clampx(int i) const { return std::min(std::max(i, 0), nx - 1); }
    int clampy(int i) const { return std::min(std::max(i, 0), ny - 1); }

    // True when every point of segment a-b (its end points included) keeps |p - c|² >= R² (a point when a == b).
    bool segmentFree(double ax, double ay, double bx, double by) const {
        double dx = bx - ax, dy = by - ay, dd = dx * dx + dy * dy;
        double ylo = std::min(ay, by), yhi = std::max(ay, by);
        int iy0 = std::max((int)std::floor((ylo - y0) / cell), 0);
        int iy1 = std::min((int)std::floor((yhi - y0) / cell), ny - 1);
        for (int iy = iy0; iy <= iy1; ++iy) {
            double yb0 = std::max(y0 + iy * cell, ylo), yb1 = std::min(y0 + (iy + 1) * cell, yhi);
            double xa = ax, xb = bx;
            if (dy != 0.0) {
                xa = ax + (yb0 - ay) / dy * dx;
                xb = ax + (yb1 - ay) / dy * dx;
            }
            int ix0 = std::max((int)std::floor((std::min(xa, xb) - x0) / cell), 0);
            int ix1 = std::min((int)std::floor((std::max(xa, xb) - x0) / cell), nx - 1);
            for (int ix = ix0; ix <= ix1; ++ix) {
                int k = iy * nx + ix;
                for (int j = first[k]; j < first[k + 1]; ++j) {
                    int i = items[j];
                    double t = 0.0;
                    if (dd > 0.0) t = std::min(1.0, std::max(0.0, ((cx[i] - ax) * dx + (cy[i] - ay) * dy) / dd));
                    double px = ax + t * dx - cx[i], py = ay + t * dy - cy[i];
                    if (px * px + py * py < r2[i]) return false;
                }
            }
        }
        return true;
    }
};

static double X(const ob::State *s) { return s->as<ob::RealVectorStateSpace::StateType>()->values[0]; }
static double Y(const ob::State *s) { return s->as<ob::RealVectorStateSpace::StateType>()->values[1]; }

class CircleChecker : public ob::StateValidityChecker {
  public:
    CircleChecker(const ob::SpaceInformationPtr &si, const CircleGrid &g) : ob::StateValidityChecker(si), g_(g) {}
    bool isValid(const ob::State *s) const override {
        return si_->satisfiesBounds(s) && g_.segmentFree(X(s), Y(s), X(s), Y(s));
    }

  private:
    const CircleGrid &g_;
};

class SegmentValidator : public ob::MotionValidator {
  public:
    SegmentValidator(const ob::SpaceInformationPtr &si, const CircleGrid &g) : ob::MotionValidator(si), g_(g) {}
    bool checkMotion(const ob::State *a, const ob::State *b) const override {
        bool ok = g_.segmentFree(X(a), Y(a), X(b), Y(b));
        ok ? valid_++ : invalid_++;
        return ok;
    }
    bool checkMotion(const ob::State *a, const ob::State *b, std::pair<ob::State *, double> &last) const override {
        // Only RRT-family "extend" uses this form; the last valid point is reported as the start.
        bool ok = checkMotion(a, b);
        if (!ok) {
            if (last.first) si_->copyState(last.first, a);
            last.second = 0.0;
        }
        return ok;
    }

  private:
    const CircleGrid &g_;
};

int main(int argc, char **argv) {
    if (argc != 2) {
        std::cerr << "usage: ompl_peer WORLD_FILE < queries\n";
        return 2;
    }
    ompl::msg::setLogLevel(ompl::msg::LOG_NONE);
    std::ifstream in(argv[1]);
    double size, margin;
    int n;
    in >> size >> margin >> n;
    std::vector<double> x(n), y(n), r(n);
    for (int i = 0; i < n; ++i) in >> x[i] >> y[i] >> r[i];
    if (!in) {
        std::cerr << "ompl_peer: cannot read " << n << " circles from " << argv[1] << "\n";
        return 2;
    }
    CircleGrid grid;
    grid.build(size, margin, x, y, r);
    const double snapshots_ms[] = {50.0, 100.0, 250.0};

    std::string planner;
    unsigned long seed;
    double budget_s;
    while (std::cin >> planner >> seed >> budget_s) {
        ompl::RNG::setSeed(seed + 1);  // OMPL ignores seed 0; footpath passes s + 1 as well
        auto space = std::make_shared<ob::RealVectorStateSpace>(2);
        space->setBounds(0.0, size);
        og::SimpleSetup ss(space);
        auto si = ss.getSpaceInformation();
        si->setStateValidityChecker(std::make_shared<CircleChecker>(si, grid));
        si->setMotionValidator(std::make_shared<SegmentValidator>(si, grid));
        ob::ScopedState<> start(space), goal(space);
        start[0] = start[1] = 1.0;
        goal[0] = goal[1] = size - 1.0;
        ss.setStartAndGoalStates(start, goal);
        ss.setOptimizationObjective(std::make_shared<ob::PathLengthOptimizationObjective>(si));
        std::function<double()> best = [] { return std::numeric_limits<double>::infinity(); };
        std::function<unsigned()> iterations = [] { return 0u; };
        if (planner == "rrtconnect") {
            auto p = std::make_shared<og::RRTConnect>(si);
            p->setRange(3.0);
            ss.setPlanner(p);
        } else if (planner == "rrtstar" || planner == "informed_rrtstar") {
            std::shared_ptr<og::RRTstar> p;
            if (planner == "rrtstar")
                p = std::make_shared<og::RRTstar>(si);
            else
                p = std::make_shared<og::InformedRRTstar>(si);
            p->setRange(3.0);
            ss.setPlanner(p);
            best = [p] { return p->bestCost().value(); };
            iterations = [p] { return p->numIterations(); };
        } else if (planner == "bitstar") {
            auto p = std::make_shared<og::BITstar>(si);
            ss.setPlanner(p);
            best = [p] { return p->bestCost().value(); };
            iterations = [p] { return p->numIterations(); };
        } else {
            std::cout << "error=unknown_planner" << std::endl;
            continue;
        }
        ss.setup();
        double first_ms = -1.0, first_cost = NAN, snap[3] = {NAN, NAN, NAN};
        auto t0 = Clock::now();
        auto elapsed_ms = [&] { return std::chrono::duration<double, std::milli>(Clock::now() - t0).count(); };
        // Polled once per planner iteration: records the first solution and the cost held at
        // each snapshot time, and stops at the budget.
        ob::PlannerTerminationCondition ptc([&] {
            double t = elapsed_ms();
            double c = best();
            if (first_ms < 0 && std::isfinite(c)) {
                first_ms = t;
                first_cost = c;
            }
            for (int k = 0; k < 3; ++k)
                if (t <= snapshots_ms[k]) snap[k] = c;
            return t >= budget_s * 1e3;
        });
        ob::PlannerStatus status = ss.solve(ptc);
        double t_end = elapsed_ms();
        bool exact = ss.haveExactSolutionPath();
        double final_cost = exact ? ss.getSolutionPath().length() : NAN;
        if (planner == "rrtconnect" && exact) {  // returns at its first solution
            first_ms = t_end;
            first_cost = final_cost;
            for (double &s : snap) s = final_cost;
        }
        for (int k = 0; k < 3; ++k)  // a snapshot past the end of the run holds the final cost
            if (t_end <= snapshots_ms[k] && exact) snap[k] = final_cost;
        std::ostringstream out;
        out << "solved=" << (exact ? 1 : 0) << " status=" << status.asString().substr(0, 1)
            << " first_ms=" << first_ms << " first_cost=" << first_cost << " iterations=" << iterations()
            << " final_cost=" << final_cost << " total_ms=" << t_end;
        for (int k = 0; k < 3; ++k) out << " cost_" << (int)snapshots_ms[k] << "=" << (std::isfinite(snap[k]) ? snap[k] : NAN);
        std::cout << out.str() << std::endl;
    }
    return 0;
}
