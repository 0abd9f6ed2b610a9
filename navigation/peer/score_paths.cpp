// Prices paths with the C++ port of navigation's validity check and cost, the code the OMPL
// peer plans with, so a test can compare it with the Rust objective. Needs no OMPL.
//
//   tandem_score_paths PROBLEM PATHS
//
// PATHS: one path per line, `n x0 y0 x1 y1 ...`. Output: one line per path, the validity
// of each state (`1`/`0`) and then the cost of each edge (`inf` when invalid).
#include "traversability.hpp"

#include <cstdio>
#include <fstream>
#include <iostream>

int main(int argc, char **argv)
{
    if (argc != 3)
    {
        std::fprintf(stderr, "usage: %s PROBLEM PATHS\n", argv[0]);
        return 2;
    }
    try
    {
        const tandem::Problem problem = tandem::read_problem(argv[1]);
        const tandem::TraversabilityCost cost(problem);
        std::ifstream in(argv[2]);
        if (!in)
            throw std::runtime_error(std::string("cannot open ") + argv[2]);
        std::string line;
        while (std::getline(in, line))
        {
            std::istringstream ls(line);
            size_t n = 0;
            if (!(ls >> n))
                throw std::runtime_error("path line without a state count");
            std::vector<tandem::Point> path(n);
            for (auto &q : path)
                if (!(ls >> q.x >> q.y))
                    throw std::runtime_error("path line shorter than its state count");
            std::string out;
            char buf[64];
            for (const auto &q : path)
                out += cost.is_valid(q) ? "1 " : "0 ";
            for (size_t i = 0; i + 1 < n; ++i)
            {
                double c;
                if (cost.edge_cost(path[i], path[i + 1], c))
                    std::snprintf(buf, sizeof buf, "%.17g ", c);
                else
                    std::snprintf(buf, sizeof buf, "inf ");
                out += buf;
            }
            std::printf("%s\n", out.c_str());
        }
    }
    catch (const std::exception &e)
    {
        std::fprintf(stderr, "tandem_score_paths: %s\n", e.what());
        return 1;
    }
    return 0;
}
