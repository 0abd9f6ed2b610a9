// OMPL's RRT* or Informed RRT* on a problem file from `navigation::ompl_peer`, with the
// validity check and the objective of `traversability.hpp` (the same as navigation's).
//
//   tandem_ompl_planner PROBLEM --planner rrtstar|informed --seed N
//                       [--budget-s 0.1] [--first-cap-s 10] [--r-nearest]
//
// Two solves from scratch, each with a fresh planner: one that stops at the first exact
// solution (or the cap) and one that runs for the budget. Prints `key value` lines:
// first_solution_s, first_solution_cost, first_solution_iterations, budget_cost,
// budget_iterations, budget_states (`inf`/`nan` when there is no solution).
#include "traversability.hpp"

#include <ompl/base/MotionValidator.h>
#include <ompl/base/OptimizationObjective.h>
#include <ompl/base/ProblemDefinition.h>
#include <ompl/base/SpaceInformation.h>
#include <ompl/base/goals/GoalState.h>
#include <ompl/base/samplers/InformedStateSampler.h>
#include <ompl/base/samplers/informed/PathLengthDirectInfSampler.h>
#include <ompl/base/spaces/RealVectorStateSpace.h>
#include <ompl/geometric/planners/rrt/InformedRRTstar.h>
#include <ompl/geometric/planners/rrt/RRTstar.h>
#include <ompl/util/Console.h>
#include <ompl/util/RandomNumbers.h>

#include <array>
#include <chrono>
#include <cstdio>
#include <iostream>
#include <memory>

namespace ob = ompl::base;
namespace og = ompl::geometric;

namespace
{
    tandem::Point point(const ob::State *s)
    {
        const auto *v = s->as<ob::RealVectorStateSpace::StateType>();
        return {v->values[0], v->values[1]};
    }

    // Edge costs by motion, so the validity check OMPL runs right after (or before) pricing
    // the same motion costs nothing: in RRT* every motion is both priced and checked, and
    // our own planner gets both from one capsule query. This only helps OMPL.
    class EdgeCache
    {
    public:
        explicit EdgeCache(const tandem::TraversabilityCost &cost) : cost_(cost)
        {
            for (auto &e : entries_)
                e.used = false;
        }

        // Cost of the motion, +inf when it is invalid.
        double edge(tandem::Point a, tandem::Point b) const
        {
            // The capsule and the cost are symmetric: store each motion once.
            if (b.x < a.x || (b.x == a.x && b.y < a.y))
                std::swap(a, b);
            Entry &e = entries_[slot(a, b)];
            if (e.used && e.a.x == a.x && e.a.y == a.y && e.b.x == b.x && e.b.y == b.y)
                return e.cost;
            double c;
            e = Entry{a, b, cost_.edge_cost(a, b, c) ? c : std::numeric_limits<double>::infinity(), true};
            return e.cost;
        }

    private:
        struct Entry
        {
            tandem::Point a, b;
            double cost;
            bool used;
        };
        static size_t slot(tandem::Point a, tandem::Point b)
        {
            uint64_t h = 1469598103934665603ull;
            for (double v : {a.x, a.y, b.x, b.y})
            {
                uint64_t bits;
                std::memcpy(&bits, &v, 8);
                h = (h ^ bits) * 1099511628211ull;
            }
            return static_cast<size_t>(h >> 52);  // 4096 slots
        }
        const tandem::TraversabilityCost &cost_;
        mutable std::array<Entry, 4096> entries_;
    };

    class CapsuleMotionValidator : public ob::MotionValidator
    {
    public:
        CapsuleMotionValidator(const ob::SpaceInformationPtr &si, const tandem::TraversabilityCost &cost,
                               const EdgeCache &cache)
          : ob::MotionValidator(si), cost_(cost), cache_(cache)
        {
        }

        bool checkMotion(const ob::State *s1, const ob::State *s2) const override
        {
            return std::isfinite(cache_.edge(point(s1), point(s2)));
        }

        // Not used by RRT*; the last valid state on a grid-resolution walk along the motion.
        bool checkMotion(const ob::State *s1, const ob::State *s2,
                         std::pair<ob::State *, double> &lastValid) const override
        {
            if (checkMotion(s1, s2))
                return true;
            const tandem::Point a = point(s1), b = point(s2);
            const double length = std::hypot(b.x - a.x, b.y - a.y);
            const int steps = std::max(1, static_cast<int>(std::ceil(length / cost_.problem().resolution_m)));
            double valid = 0.0;
            for (int k = 1; k <= steps; ++k)
            {
                const double t = static_cast<double>(k) / steps;
                const tandem::Point q{a.x + (b.x - a.x) * t, a.y + (b.y - a.y) * t};
                if (!cost_.is_motion_valid(a, q))
                    break;
                valid = t;
            }
            if (lastValid.first != nullptr)
                si_->getStateSpace()->interpolate(s1, s2, valid, lastValid.first);
            lastValid.second = valid;
            return false;
        }

    private:
        const tandem::TraversabilityCost &cost_;
        const EdgeCache &cache_;
    };

    // Our cost is at least (w_length + w_traversability) times the length, so the states that
    // can improve a solution of cost c lie in the ellipse of path length c / (w_l + w_t):
    // OMPL's direct path-length sampler on the scaled cost. Without it OMPL would fall back to
    // rejection sampling for a custom objective; this gives Informed RRT* its best sampler.
    class ScaledPathLengthSampler : public ob::InformedSampler
    {
    public:
        ScaledPathLengthSampler(const ob::ProblemDefinitionPtr &pdef, unsigned int maxCalls, double per_m)
          : ob::InformedSampler(pdef, maxCalls), inner_(pdef, maxCalls), per_m_(per_m)
        {
        }
        bool sampleUniform(ob::State *s, const ob::Cost &maxCost) override
        {
            return inner_.sampleUniform(s, scale(maxCost));
        }
        bool sampleUniform(ob::State *s, const ob::Cost &minCost, const ob::Cost &maxCost) override
        {
            return inner_.sampleUniform(s, scale(minCost), scale(maxCost));
        }
        bool hasInformedMeasure() const override
        {
            return true;
        }
        double getInformedMeasure(const ob::Cost &c) const override
        {
            return inner_.getInformedMeasure(scale(c));
        }
        double getInformedMeasure(const ob::Cost &minCost, const ob::Cost &maxCost) const override
        {
            return static_cast<const ob::InformedSampler &>(inner_).getInformedMeasure(scale(minCost), scale(maxCost));
        }

    private:
        ob::Cost scale(const ob::Cost &c) const
        {
            return ob::Cost(c.value() / per_m_);
        }
        ob::PathLengthDirectInfSampler inner_;
        double per_m_;
    };

    class TraversabilityObjective : public ob::OptimizationObjective
    {
    public:
        TraversabilityObjective(const ob::SpaceInformationPtr &si, const tandem::TraversabilityCost &cost,
                                const EdgeCache &cache)
          : ob::OptimizationObjective(si), cost_(cost), cache_(cache)
        {
            description_ = "tandem traversability (weighted length + length / mean traversability)";
            const double per_m = cost.lower_bound_per_m();
            setCostToGoHeuristic([per_m](const ob::State *s, const ob::Goal *goal) {
                return ob::Cost(per_m * std::max(0.0, goal->as<ob::GoalRegion>()->distanceGoal(s)));
            });
        }
        ob::Cost stateCost(const ob::State *) const override
        {
            return identityCost();
        }
        ob::Cost motionCost(const ob::State *s1, const ob::State *s2) const override
        {
            return ob::Cost(cache_.edge(point(s1), point(s2)));
        }
        ob::Cost motionCostHeuristic(const ob::State *s1, const ob::State *s2) const override
        {
            const tandem::Point a = point(s1), b = point(s2);
            const double dx = b.x - a.x, dy = b.y - a.y;
            return ob::Cost(cost_.lower_bound_per_m() * std::sqrt(dx * dx + dy * dy));
        }
        ob::InformedSamplerPtr allocInformedStateSampler(const ob::ProblemDefinitionPtr &pdef,
                                                         unsigned int maxCalls) const override
        {
            return std::make_shared<ScaledPathLengthSampler>(pdef, maxCalls, cost_.lower_bound_per_m());
        }

    private:
        const tandem::TraversabilityCost &cost_;
        const EdgeCache &cache_;
    };

    struct Result
    {
        double seconds = 0;
        double cost = std::numeric_limits<double>::infinity();
        unsigned long iterations = 0;
        unsigned long states = 0;
    };

    Result solve(const tandem::TraversabilityCost &cost, bool informed, bool r_nearest, bool stop_at_first,
                 double seconds)
    {
        const tandem::Problem &p = cost.problem();
        auto space = std::make_shared<ob::RealVectorStateSpace>(2);
        ob::RealVectorBounds bounds(2);
        const tandem::Point lo = cost.sampling_min(), hi = cost.sampling_max();
        bounds.setLow(0, lo.x);
        bounds.setLow(1, lo.y);
        bounds.setHigh(0, hi.x);
        bounds.setHigh(1, hi.y);
        space->setBounds(bounds);
        auto si = std::make_shared<ob::SpaceInformation>(space);
        EdgeCache cache(cost);
        si->setStateValidityChecker([&cost](const ob::State *s) { return cost.is_valid(point(s)); });
        si->setMotionValidator(std::make_shared<CapsuleMotionValidator>(si, cost, cache));
        si->setup();

        ob::ScopedState<> start(space), goal(space);
        start[0] = p.start.x;
        start[1] = p.start.y;
        goal[0] = p.goal.x;
        goal[1] = p.goal.y;
        auto pdef = std::make_shared<ob::ProblemDefinition>(si);
        pdef->setStartAndGoalStates(start, goal);
        auto objective = std::make_shared<TraversabilityObjective>(si, cost, cache);
        // An infinite threshold is met by any solution: RRT* then stops at its first one.
        objective->setCostThreshold(stop_at_first ? objective->infiniteCost() : ob::Cost(0.0));
        pdef->setOptimizationObjective(objective);

        std::shared_ptr<og::RRTstar> planner =
            informed ? std::make_shared<og::InformedRRTstar>(si) : std::make_shared<og::RRTstar>(si);
        planner->setRange(p.max_step_m);
        planner->setGoalBias(p.goal_bias);
        if (r_nearest)
            planner->setKNearest(false);
        planner->setProblemDefinition(pdef);
        planner->setup();

        const auto t0 = std::chrono::steady_clock::now();
        const ob::PlannerStatus status = planner->solve(ob::timedPlannerTerminationCondition(seconds));
        const auto t1 = std::chrono::steady_clock::now();
        Result r;
        r.seconds = std::chrono::duration<double>(t1 - t0).count();
        if (status == ob::PlannerStatus::EXACT_SOLUTION)
            r.cost = planner->bestCost().value();
        r.iterations = planner->numIterations();
        ob::PlannerData data(si);
        planner->getPlannerData(data);
        r.states = data.numVertices();
        return r;
    }
}  // namespace

int main(int argc, char **argv)
{
    if (argc < 2)
    {
        std::fprintf(stderr, "usage: %s PROBLEM --planner rrtstar|informed --seed N [--budget-s S] "
                             "[--first-cap-s S] [--r-nearest]\n",
                     argv[0]);
        return 2;
    }
    std::string planner = "rrtstar";
    unsigned long seed = 1;
    double budget_s = 0.1, first_cap_s = 10.0;
    bool r_nearest = false;
    for (int i = 2; i < argc; ++i)
    {
        const std::string a = argv[i];
        auto value = [&]() -> std::string {
            if (i + 1 >= argc)
                throw std::runtime_error("missing value for " + a);
            return argv[++i];
        };
        try
        {
            if (a == "--planner")
                planner = value();
            else if (a == "--seed")
                seed = std::stoul(value());
            else if (a == "--budget-s")
                budget_s = std::stod(value());
            else if (a == "--first-cap-s")
                first_cap_s = std::stod(value());
            else if (a == "--r-nearest")
                r_nearest = true;
            else
                throw std::runtime_error("unknown argument " + a);
        }
        catch (const std::exception &e)
        {
            std::fprintf(stderr, "%s\n", e.what());
            return 2;
        }
    }
    if (planner != "rrtstar" && planner != "informed")
    {
        std::fprintf(stderr, "unknown planner %s\n", planner.c_str());
        return 2;
    }
    try
    {
        ompl::msg::setLogLevel(ompl::msg::LOG_ERROR);
        // OMPL seeds every generator from one process-wide seed, which must be set before
        // the first generator exists; 0 is not a valid seed.
        ompl::RNG::setSeed(static_cast<std::uint_fast32_t>(seed + 1));
        const tandem::Problem problem = tandem::read_problem(argv[1]);
        const tandem::TraversabilityCost cost(problem);
        const bool informed = planner == "informed";
        const Result first = solve(cost, informed, r_nearest, true, first_cap_s);
        const Result budget = solve(cost, informed, r_nearest, false, budget_s);
        const bool found = std::isfinite(first.cost);
        std::printf("first_solution_s %.9g\n", found ? first.seconds : std::nan(""));
        std::printf("first_solution_cost %.17g\n", first.cost);
        std::printf("first_solution_iterations %lu\n", first.iterations);
        std::printf("budget_cost %.17g\n", budget.cost);
        std::printf("budget_iterations %lu\n", budget.iterations);
        std::printf("budget_states %lu\n", budget.states);
    }
    catch (const std::exception &e)
    {
        std::fprintf(stderr, "tandem_ompl_planner: %s\n", e.what());
        return 1;
    }
    return 0;
}
