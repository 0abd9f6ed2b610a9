// The planning problem of the OMPL comparison, read from the file `navigation::ompl_peer`
// writes, and a C++ port of `footprint.rs` + `cost.rs`: the same capsule validity check
// and the same edge cost, operation for operation, so both planners price every motion
// identically (the Rust test `ompl_peer_prices_paths_like_navigation` checks it).
//
// File: text lines `key value` up to a line `data`, then `cols * rows` little-endian f32
// traversability values, row-major from the grid's lowest row (NaN = unknown).
#pragma once

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <cstring>
#include <fstream>
#include <limits>
#include <map>
#include <sstream>
#include <stdexcept>
#include <string>
#include <vector>

namespace tandem
{
    struct Point
    {
        double x, y;
    };

    struct Problem
    {
        double origin_x_m = 0, origin_y_m = 0, resolution_m = 0;
        uint32_t cols = 0, rows = 0;
        std::vector<float> traversability;
        double footprint_radius_m = 0;
        float unknown_traversability = 0, min_traversability = 0;
        double length_weight = 0, traversability_weight = 0;
        Point start{0, 0}, goal{0, 0};
        double max_step_m = 0, goal_bias = 0;
    };

    inline Problem read_problem(const std::string &path)
    {
        std::ifstream in(path, std::ios::binary);
        if (!in)
            throw std::runtime_error("cannot open problem file " + path);
        std::map<std::string, std::string> kv;
        std::string line;
        bool data = false;
        while (std::getline(in, line))
        {
            if (line == "data")
            {
                data = true;
                break;
            }
            std::istringstream ls(line);
            std::string key, value;
            if (ls >> key >> value)
                kv[key] = value;
        }
        if (!data)
            throw std::runtime_error("problem file has no data section");
        auto num = [&](const char *key) {
            auto it = kv.find(key);
            if (it == kv.end())
                throw std::runtime_error(std::string("problem file lacks ") + key);
            return std::strtod(it->second.c_str(), nullptr);
        };
        Problem p;
        p.origin_x_m = num("origin_x_m");
        p.origin_y_m = num("origin_y_m");
        p.resolution_m = num("resolution_m");
        p.cols = static_cast<uint32_t>(num("cols"));
        p.rows = static_cast<uint32_t>(num("rows"));
        p.footprint_radius_m = num("footprint_radius_m");
        p.unknown_traversability = static_cast<float>(num("unknown_traversability"));
        p.min_traversability = static_cast<float>(num("min_traversability"));
        p.length_weight = num("length_weight");
        p.traversability_weight = num("traversability_weight");
        p.start = {num("start_x_m"), num("start_y_m")};
        p.goal = {num("goal_x_m"), num("goal_y_m")};
        p.max_step_m = num("max_step_m");
        p.goal_bias = num("goal_bias");
        const size_t n = static_cast<size_t>(p.cols) * p.rows;
        p.traversability.resize(n);
        std::vector<unsigned char> bytes(n * 4);
        in.read(reinterpret_cast<char *>(bytes.data()), static_cast<std::streamsize>(bytes.size()));
        if (static_cast<size_t>(in.gcount()) != bytes.size())
            throw std::runtime_error("problem file data section is short");
        for (size_t i = 0; i < n; ++i)
        {
            uint32_t bits = uint32_t(bytes[4 * i]) | uint32_t(bytes[4 * i + 1]) << 8 |
                            uint32_t(bytes[4 * i + 2]) << 16 | uint32_t(bytes[4 * i + 3]) << 24;
            std::memcpy(&p.traversability[i], &bits, 4);
        }
        return p;
    }

    // Rust's `f as i64`: saturating, NaN to 0.
    inline int64_t saturating_i64(double f)
    {
        if (std::isnan(f))
            return 0;
        if (f <= -9.2e18)
            return std::numeric_limits<int64_t>::min();
        if (f >= 9.2e18)
            return std::numeric_limits<int64_t>::max();
        return static_cast<int64_t>(f);
    }

    // footprint.rs ceil_i64 / floor_i64: `ceil(x) as i64` without the libm call.
    inline int64_t ceil_i64(double x)
    {
        const int64_t t = saturating_i64(x);
        if (static_cast<double>(t) < x)
            return t == std::numeric_limits<int64_t>::max() ? t : t + 1;
        return t;
    }

    inline int64_t floor_i64(double x)
    {
        const int64_t t = saturating_i64(x);
        if (static_cast<double>(t) > x)
            return t == std::numeric_limits<int64_t>::min() ? t : t - 1;
        return t;
    }

    // Intersects `interval` with {x : lo <= coef x + offset <= hi}; inv_coef = 1 / coef.
    inline bool clip(double &x_lo, double &x_hi, double coef, double inv_coef, double offset, double lo, double hi)
    {
        if (std::fabs(coef) < 1e-12)
        {
            if (offset < lo || offset > hi)
                return false;
        }
        else
        {
            const double p = (lo - offset) * inv_coef, q = (hi - offset) * inv_coef;
            x_lo = std::max(x_lo, std::min(p, q));
            x_hi = std::min(x_hi, std::max(p, q));
        }
        return x_lo <= x_hi;
    }

    // footprint.rs Capsule: the per-query terms of every row query, computed once.
    struct Capsule
    {
        Point a, b;
        double r, r2, abx, aby, len2, length, ux, uy, inv_ux, inv_uy;

        Capsule(Point a_, Point b_, double radius) : a(a_), b(b_), r(radius), r2(radius * radius)
        {
            abx = b.x - a.x;
            aby = b.y - a.y;
            length = std::sqrt(abx * abx + aby * aby);
            len2 = abx * abx + aby * aby;
            ux = length > 0.0 ? abx / length : 0.0;
            uy = length > 0.0 ? aby / length : 0.0;
            inv_ux = 1.0 / ux;
            inv_uy = 1.0 / uy;
        }

        // segment_distance_squared(p, a, b), operation for operation.
        double distance_squared(Point p) const
        {
            double t = 0.0;
            if (len2 > 0.0)
            {
                t = ((p.x - a.x) * abx + (p.y - a.y) * aby) / len2;
                t = std::min(std::max(t, 0.0), 1.0);
            }
            const double dx = p.x - (a.x + abx * t), dy = p.y - (a.y + aby * t);
            return dx * dx + dy * dy;
        }

        bool row_interval(double y, double &lo, double &hi) const
        {
            lo = std::numeric_limits<double>::infinity();
            hi = -std::numeric_limits<double>::infinity();
            for (Point c : {a, b})
            {
                const double dy = y - c.y;
                const double w2 = r * r - dy * dy;
                if (w2 >= 0.0)
                {
                    const double w = std::sqrt(w2);
                    lo = std::min(lo, c.x - w);
                    hi = std::max(hi, c.x + w);
                }
            }
            if (length > 0.0)
            {
                const double dy = y - a.y;
                double b_lo = -std::numeric_limits<double>::infinity();
                double b_hi = std::numeric_limits<double>::infinity();
                if (clip(b_lo, b_hi, uy, inv_uy, -dy * ux, -r, r) &&
                    clip(b_lo, b_hi, ux, inv_ux, dy * uy, 0.0, length))
                {
                    lo = std::min(lo, a.x + b_lo);
                    hi = std::max(hi, a.x + b_hi);
                }
            }
            return lo <= hi;
        }
    };

    inline float effective_traversability(float value, float unknown)
    {
        if (std::isnan(value))
            return unknown;
        return std::min(std::max(value, 0.0f), 1.0f);
    }

    class TraversabilityCost
    {
    public:
        explicit TraversabilityCost(const Problem &p)
          : p_(p), stride_(static_cast<size_t>(p.cols) + 1)
        {
            blocked_.assign(p.rows * stride_, 0);
            sum_.assign(p.rows * stride_, 0.0);
            for (uint32_t row = 0; row < p.rows; ++row)
            {
                uint32_t blocked = 0;
                double sum = 0.0;
                for (uint32_t col = 0; col < p.cols; ++col)
                {
                    const float e = effective_traversability(p.traversability[size_t(row) * p.cols + col],
                                                             p.unknown_traversability);
                    blocked += e <= p.min_traversability ? 1u : 0u;
                    sum += static_cast<double>(e);
                    blocked_[row * stride_ + col + 1] = blocked;
                    sum_[row * stride_ + col + 1] = sum;
                }
            }
        }

        const Problem &problem() const
        {
            return p_;
        }

        Point sampling_min() const
        {
            const double r = p_.footprint_radius_m;
            return {p_.origin_x_m + r, p_.origin_y_m + r};
        }

        Point sampling_max() const
        {
            const double r = p_.footprint_radius_m;
            return {p_.origin_x_m + static_cast<double>(p_.cols) * p_.resolution_m - r,
                    p_.origin_y_m + static_cast<double>(p_.rows) * p_.resolution_m - r};
        }

        bool circle_inside_map(Point q) const
        {
            const Point lo = sampling_min(), hi = sampling_max();
            return q.x >= lo.x && q.y >= lo.y && q.x <= hi.x && q.y <= hi.y;
        }

        // footprint.rs capsule_is_free: the bounding-box and inscribed-square tests first.
        bool is_motion_valid(Point a, Point b) const
        {
            if (!circle_inside_map(a) || !circle_inside_map(b))
                return false;
            const double r = p_.footprint_radius_m;
            const double outer = r + 1e-9;
            if (!any_blocked_in(std::min(a.x, b.x) - outer, std::min(a.y, b.y) - outer, std::max(a.x, b.x) + outer,
                                std::max(a.y, b.y) + outer))
                return true;
            const double half = r * 0.70710678118654752440 * (1.0 - 1e-9);
            for (Point c : {a, b})
                if (any_blocked_in(c.x - half, c.y - half, c.x + half, c.y + half))
                    return false;
            uint32_t n;
            double s;
            return capsule(a, b, false, n, s);
        }

        bool is_valid(Point q) const
        {
            return is_motion_valid(q, q);
        }

        // `false` when the motion is invalid; else `cost` is set.
        bool edge_cost(Point a, Point b, double &cost) const
        {
            if (!circle_inside_map(a) || !circle_inside_map(b))
                return false;
            uint32_t n;
            double s;
            if (!capsule(a, b, true, n, s))
                return false;
            const double dx = b.x - a.x, dy = b.y - a.y;
            const double length = std::sqrt(dx * dx + dy * dy);
            const double inverse_mean = static_cast<double>(n) / s;
            cost = p_.length_weight * length + p_.traversability_weight * length * inverse_mean;
            return true;
        }

        double lower_bound_per_m() const
        {
            return p_.length_weight + p_.traversability_weight;
        }

    private:
        // terrain::GridGeometry::rect_covering: first cell whose centre is >= v ...
        uint32_t lo_index(double v, double o, uint32_t n) const
        {
            const double f = std::ceil((v - o) / p_.resolution_m - 0.5);
            if (std::isnan(f))
                return 0;
            return static_cast<uint32_t>(std::min(std::max(f, 0.0), static_cast<double>(n)));
        }

        // ... and one past the last cell whose centre is <= v.
        uint32_t hi_index(double v, double o, uint32_t n) const
        {
            const double f = std::floor((v - o) / p_.resolution_m - 0.5) + 1.0;
            if (std::isnan(f))
                return 0;
            return static_cast<uint32_t>(std::min(std::max(f, 0.0), static_cast<double>(n)));
        }

        // footprint.rs any_blocked_in over rect_covering(min, max).
        bool any_blocked_in(double min_x, double min_y, double max_x, double max_y) const
        {
            const uint32_t c0 = lo_index(min_x, p_.origin_x_m, p_.cols), c1 = hi_index(max_x, p_.origin_x_m, p_.cols);
            const uint32_t r0 = lo_index(min_y, p_.origin_y_m, p_.rows), r1 = hi_index(max_y, p_.origin_y_m, p_.rows);
            if (c0 >= c1)
                return false;
            for (uint32_t row = r0; row < r1; ++row)
                if (blocked_[row * stride_ + c1] > blocked_[row * stride_ + c0])
                    return true;
            return false;
        }

        // footprint.rs: for_each_row_run + row_run + capsule_stats / capsule_is_free.
        bool capsule(Point a, Point b, bool stats, uint32_t &count, double &sum) const
        {
            count = 0;
            sum = 0.0;
            const double r = p_.footprint_radius_m;
            const double res = p_.resolution_m;
            const double min_y = std::min(a.y, b.y) - r, max_y = std::max(a.y, b.y) + r;
            const uint32_t row0 = lo_index(min_y, p_.origin_y_m, p_.rows);
            const uint32_t row1 = hi_index(max_y, p_.origin_y_m, p_.rows);
            const Capsule capsule(a, b, r);
            const double inv_res = 1.0 / res;
            const int64_t last = static_cast<int64_t>(p_.cols) - 1;
            for (uint32_t row = row0; row < row1; ++row)
            {
                const double y = p_.origin_y_m + (static_cast<double>(row) + 0.5) * res;
                double x_lo, x_hi;
                if (!capsule.row_interval(y, x_lo, x_hi))
                    continue;
                auto to_col = [&](double x) { return (x - p_.origin_x_m) * inv_res - 0.5; };
                int64_t lo = std::max<int64_t>(ceil_i64(to_col(x_lo)), 0);
                int64_t hi = std::min<int64_t>(floor_i64(to_col(x_hi)), last);
                auto inside = [&](int64_t col) {
                    const Point centre{p_.origin_x_m + (static_cast<double>(static_cast<uint32_t>(col)) + 0.5) * res,
                                       y};
                    return capsule.distance_squared(centre) <= capsule.r2;
                };
                while (lo > 0 && lo <= last + 1 && inside(lo - 1))
                    --lo;
                while (lo <= hi && !inside(lo))
                    ++lo;
                while (hi >= -1 && hi < last && inside(hi + 1))
                    ++hi;
                while (hi >= lo && !inside(hi))
                    --hi;
                if (lo > hi)
                    continue;
                const size_t offset = row * stride_;
                if (blocked_[offset + hi + 1] > blocked_[offset + lo])
                    return false;
                if (stats)
                {
                    count += static_cast<uint32_t>(hi + 1 - lo);
                    sum += sum_[offset + hi + 1] - sum_[offset + lo];
                }
            }
            return true;
        }

        Problem p_;
        size_t stride_;
        std::vector<uint32_t> blocked_;
        std::vector<double> sum_;
    };
}  // namespace tandem
