// bench_server: load test of a running terragrid-server (started by scripts/bench_server.sh).
//
// Posts the shared KITTI scans 0–9 in a loop, each with its own rotation but placed `--step`
// metres further along a straight line (so the map keeps growing: 1000 scans × 5 m = 5 km),
// either as fast as the server answers (--rate 0) or paced at --rate scans/s. Meanwhile one
// thread GETs terrain tiles around the vehicle. Prints POST→labels latency (median, p99) next to
// the server's own segmentation time, sustained scans/s, octree insertion per scan and its lag,
// tile latency under load, and the server's peak RSS (--pid, from /proc).
//
//   bench_server --url http://127.0.0.1:PORT [--scans 1000] [--rate 0] [--step 5] [--pid PID]
//                [--token T] [--client raw|httplib] [--json]
// The scans go through RawHttpClient (one writev per request, large reads: the figure is the
// server's) unless --client httplib.
#include <dirent.h>
#include <algorithm>
#include <atomic>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <fstream>
#include <iostream>
#include <map>
#include <nlohmann/json.hpp>
#include <string>
#include <thread>
#include <vector>

#include "load_client.hpp"
#include "raw_http_client.hpp"
// httplib after Eigen.
#include <httplib.h>

namespace {

using nlohmann::json;

// The server's stages of one scan from its Server-Timing header ("read;dur=0.5, decode;dur=…"),
// appended per name; a header without them adds nothing.
void addServerTiming(const std::string& header,
                     std::vector<std::pair<std::string, std::vector<double>>>& stages) {
  std::size_t at = 0;
  while (at < header.size()) {
    std::size_t end = header.find(',', at);
    if (end == std::string::npos) end = header.size();
    const std::string item = header.substr(at, end - at);
    at = end + 1;
    const std::size_t semi = item.find(";dur=");
    if (semi == std::string::npos) continue;
    std::string name = item.substr(0, semi);
    name.erase(0, name.find_first_not_of(' '));
    const double ms = std::strtod(item.c_str() + semi + 5, nullptr);
    auto it =
        std::find_if(stages.begin(), stages.end(), [&](const auto& s) { return s.first == name; });
    if (it == stages.end()) it = stages.insert(stages.end(), {name, {}});
    it->second.push_back(ms);
  }
}
using terragrid::bench::Clock;
using terragrid::bench::msSince;
using terragrid::bench::percentile;
using terragrid::bench::procKb;

// On-CPU time of the server's threads by name (/proc/PID/task/*/comm and the first field of
// schedstat, ns): the octree worker, its applier and the ingest thread name themselves; every
// other thread is summed as "other". Threads that started after `before` count from zero.
std::map<std::string, double> threadCpuMs(int pid) {
  std::map<std::string, double> ms;
  const std::string dir = "/proc/" + std::to_string(pid) + "/task";
  DIR* d = opendir(dir.c_str());
  if (d == nullptr) return ms;
  while (const dirent* e = readdir(d)) {
    if (e->d_name[0] == '.') continue;
    std::ifstream comm(dir + "/" + e->d_name + "/comm"),
        sched(dir + "/" + e->d_name + "/schedstat");
    std::string name;
    double ns = 0.0;
    if (!std::getline(comm, name) || !(sched >> ns)) continue;
    if (name != "octree-worker" && name != "octree-apply" && name != "ingest") name = "other";
    ms[name] += ns * 1e-6;
  }
  closedir(d);
  return ms;
}

}  // namespace

int main(int argc, char** argv) {
  std::string url, token,
      client_kind = "raw",
      sequence = std::string(TERRAGRID_SHARED_DIR) + "/data/semantickitti/sequences/00";
  int scans = 1000, pid = 0;
  double rate = 0.0, step = 5.0;
  bool as_json = false;
  for (int i = 1; i < argc; ++i) {
    const std::string a = argv[i];
    auto next = [&]() -> std::string {
      if (i + 1 >= argc) {
        std::cerr << a << " needs a value\n";
        std::exit(2);
      }
      return argv[++i];
    };
    if (a == "--url")
      url = next();
    else if (a == "--scans")
      scans = std::stoi(next());
    else if (a == "--rate")
      rate = std::stod(next());
    else if (a == "--step")
      step = std::stod(next());
    else if (a == "--pid")
      pid = std::stoi(next());
    else if (a == "--token")
      token = next();
    else if (a == "--sequence")
      sequence = next();
    else if (a == "--client")
      client_kind = next();
    else if (a == "--json")
      as_json = true;
    else {
      std::cerr << "usage: bench_server --url URL [--scans N] [--rate R] [--step M] [--pid PID] "
                   "[--token T] [--sequence DIR] [--client raw|httplib] [--json]\n";
      return 2;
    }
  }
  if (client_kind != "raw" && client_kind != "httplib") {
    std::cerr << "bench_server: --client is raw or httplib, got '" << client_kind << "'\n";
    return 2;
  }
  if (url.rfind("http://", 0) != 0) {
    std::cerr << "bench_server: --url http://HOST:PORT is required\n";
    return 2;
  }
  const std::string hostport = url.substr(7);
  const std::string host = hostport.substr(0, hostport.rfind(':'));
  const int port = std::stoi(hostport.substr(hostport.rfind(':') + 1));

  const terragrid::bench::Drive drive = terragrid::bench::loadDrive(sequence, false);
  if (drive.bodies.empty()) {
    std::cerr << "bench_server: no scans in " << sequence << "\n";
    return 1;
  }
  const Eigen::Vector3d start = drive.start;

  httplib::Headers headers = {{"Accept", "application/octet-stream"}};
  if (!token.empty()) headers.emplace("Authorization", "Bearer " + token);

  std::atomic<bool> done{false};
  std::atomic<double> vehicle_x{start.x()}, vehicle_y{start.y()};
  std::vector<double> tile_ms;
  std::thread tiler([&] {
    httplib::Client c(host, port);
    c.set_tcp_nodelay(true);
    c.set_read_timeout(60, 0);
    for (int k = 0; !done; ++k) {
      const std::string path = terragrid::bench::tileAround(vehicle_x, vehicle_y, k);
      const auto t0 = Clock::now();
      auto r = c.Get(path.c_str());
      if (r && r->status == 200) tile_ms.push_back(msSince(t0));
      std::this_thread::sleep_for(std::chrono::milliseconds(20));
    }
  });

  httplib::Client client(host, port);
  client.set_tcp_nodelay(true);
  client.set_keep_alive(true);  // a vehicle keeps its connection open
  client.set_read_timeout(120, 0);
  client.set_write_timeout(120, 0);
  terragrid::bench::RawHttpClient raw(host, port);
  const std::string raw_headers = "Accept: application/octet-stream\r\n" +
                                  (token.empty() ? "" : "Authorization: Bearer " + token + "\r\n");
  std::vector<double> latency, seg, server_total;
  // Server-Timing stages per scan, and what is left of POST → labels outside them (the request
  // head and the answer on the wire, the answer built and written, the client's own reading).
  std::vector<std::pair<std::string, std::vector<double>>> stages;
  std::vector<double> outside;
  std::vector<double> lag_samples;
  double insert_ms_sum = 0.0;
  int insert_samples = 0, failures = 0;
  const std::map<std::string, double> cpu_before =
      pid > 0 ? threadCpuMs(pid) : std::map<std::string, double>{};
  const auto begin = Clock::now();
  for (int k = 0; k < scans; ++k) {
    if (rate > 0) {
      const auto due = begin + std::chrono::duration_cast<Clock::duration>(
                                   std::chrono::duration<double>(k / rate));
      std::this_thread::sleep_until(due);
    }
    const std::string& body = drive.body(k);
    const terragrid::Pose pose = drive.pose(k, step);
    const std::string path = drive.path(k, step);
    // Status, label bytes and the server's timing headers, from either client.
    int status = 0;
    std::size_t label_bytes = 0;
    std::string seg_ms, total_ms, timing;
    const auto t0 = Clock::now();
    if (client_kind == "raw") {
      try {
        const terragrid::bench::RawResponse r =
            raw.post(path, raw_headers, body, "application/octet-stream");
        status = r.status, label_bytes = r.body.size();
        seg_ms = r.header("x-segmentation-ms"), total_ms = r.header("x-total-ms");
        timing = r.header("server-timing");
      } catch (const std::exception& e) {
        std::cerr << "bench_server: " << e.what() << "\n";
      }
    } else if (auto r = client.Post(path.c_str(), headers, body, "application/octet-stream")) {
      status = r->status, label_bytes = r->body.size();
      seg_ms = r->get_header_value("X-Segmentation-Ms");
      total_ms = r->get_header_value("X-Total-Ms");
      timing = r->get_header_value("Server-Timing");
    }
    const double ms = msSince(t0);
    if (status != 200 || label_bytes * 16 != body.size()) {
      ++failures;
      continue;
    }
    latency.push_back(ms);
    addServerTiming(timing, stages);
    double in_server = 0.0;
    for (const auto& [name, values] : stages)
      if (values.size() == latency.size()) in_server += values.back();
    outside.push_back(ms - in_server);
    seg.push_back(std::stod(seg_ms));
    server_total.push_back(std::stod(total_ms));
    vehicle_x = pose.translation().x();
    vehicle_y = pose.translation().y();
    if (k % 20 == 19) {
      auto s = client.Get("/api/v1/status");
      if (s && s->status == 200) {
        const json j = json::parse(s->body);
        lag_samples.push_back(j["octree_lag_scans"].get<double>());
        insert_ms_sum += j["octree"]["insert_ms_last"].get<double>();
        ++insert_samples;
      }
    }
  }
  const double wall_s = msSince(begin) / 1e3;
  // Let the octree catch up, then read its totals.
  json status;
  const auto drain = Clock::now();
  for (;;) {
    auto s = client.Get("/api/v1/status");
    if (s && s->status == 200) status = json::parse(s->body);
    if (status.is_object() && status["octree_lag_scans"].get<int>() == 0) break;
    if (msSince(drain) > 120000) break;
    std::this_thread::sleep_for(std::chrono::milliseconds(50));
  }
  const double drain_s = msSince(drain) / 1e3;
  done = true;
  tiler.join();
  // The server's CPU over the run and the drain, per scan answered.
  json thread_cpu = json::object();
  if (pid > 0 && !latency.empty()) {
    double total = 0.0;
    std::map<std::string, double> after = threadCpuMs(pid);
    for (auto& [name, ms] : after) {
      const auto b = cpu_before.find(name);
      const double per_scan =
          (ms - (b == cpu_before.end() ? 0.0 : b->second)) / static_cast<double>(latency.size());
      thread_cpu[name] = per_scan;
      total += per_scan;
    }
    thread_cpu["total"] = total;
  }

  const double med_latency = percentile(latency, 0.5), med_seg = percentile(seg, 0.5);
  const json& o = status["octree"];
  json stage_medians = json::object();
  for (const auto& [name, values] : stages) stage_medians[name] = percentile(values, 0.5);
  if (!stages.empty()) stage_medians["outside"] = percentile(outside, 0.5);
  const double inserted = o["scans_inserted"].get<double>();
  json out = {
      {"scans_posted", scans},
      {"failures", failures},
      {"rate_requested", rate},
      {"client", client_kind},
      {"path_length_m", step * scans},
      {"post_to_labels_ms", {{"median", med_latency}, {"p99", percentile(latency, 0.99)}}},
      {"server_request_ms", {{"median", percentile(server_total, 0.5)}}},
      {"segmentation_ms", {{"median", med_seg}, {"p99", percentile(seg, 0.99)}}},
      {"overhead_ms_median", med_latency - med_seg},
      {"stage_ms_median", stage_medians},
      {"scans_per_second", latency.size() / wall_s},
      {"octree",
       {{"scans_inserted", inserted},
        {"scans_dropped", o["scans_dropped"]},
        {"updates", o["updates"]},
        {"inserted_per_second", inserted / (wall_s + drain_s)},
        {"insert_ms_per_scan_mean_sampled", insert_samples ? insert_ms_sum / insert_samples : 0.0},
        {"lag_scans_median", percentile(lag_samples, 0.5)},
        {"lag_scans_max", percentile(lag_samples, 1.0)},
        {"drain_s", drain_s},
        {"nodes", o["nodes"]},
        {"memory_bytes", o["memory_bytes"]},
        {"lock_hold_max_ms", o["lock_hold_max_ms"]},
        {"lock_holds_over_50ms", o["lock_holds_over_50ms"]}}},
      {"server_cpu_ms_per_scan", thread_cpu},
      {"tile_ms",
       {{"median", percentile(tile_ms, 0.5)},
        {"p99", percentile(tile_ms, 0.99)},
        {"count", tile_ms.size()}}},
  };
  if (pid > 0) {
    out["server_peak_rss_mib"] = procKb(pid, "VmHWM:") / 1024.0;
    out["server_rss_mib"] = procKb(pid, "VmRSS:") / 1024.0;
  }
  if (as_json) {
    std::cout << out.dump(2) << "\n";
    return failures == 0 ? 0 : 1;
  }
  std::printf("scans posted            %d (%d failed), path %.0f m, rate %s\n", scans, failures,
              step * scans, rate > 0 ? std::to_string(rate).c_str() : "max");
  std::printf("POST->labels            median %.2f ms, p99 %.2f ms\n", med_latency,
              percentile(latency, 0.99));
  std::printf("segmentation (server)   median %.2f ms, p99 %.2f ms\n", med_seg,
              percentile(seg, 0.99));
  std::printf("server handler->labels  median %.2f ms (parse, queue, segmentation)\n",
              percentile(server_total, 0.5));
  std::vector<double> beside_seg;  // per scan: POST → labels minus its own segmentation
  for (std::size_t i = 0; i < latency.size(); ++i) beside_seg.push_back(latency[i] - seg[i]);
  std::printf("overhead over seg.      median %.2f ms (per scan: median %.2f ms)\n",
              med_latency - med_seg, percentile(beside_seg, 0.5));
  if (!stages.empty()) {
    std::printf("stages (median ms)     ");
    for (const auto& [name, values] : stages)
      std::printf(" %s %.2f", name.c_str(), percentile(values, 0.5));
    std::printf(" | outside them %.2f\n", percentile(outside, 0.5));
    auto mean = [](const std::vector<double>& v) {
      double sum = 0.0;
      for (double x : v) sum += x;
      return v.empty() ? 0.0 : sum / static_cast<double>(v.size());
    };
    std::printf("stages (mean ms)       ");
    for (const auto& [name, values] : stages) std::printf(" %s %.2f", name.c_str(), mean(values));
    std::printf(" | outside them %.2f; POST->labels mean %.2f\n", mean(outside), mean(latency));
  }
  std::printf("sustained ingest        %.1f scans/s\n", latency.size() / wall_s);
  std::printf(
      "octree                  %.0f inserted (%.1f/s incl. %.1f s drain), %s dropped, "
      "%s updates\n",
      inserted, inserted / (wall_s + drain_s), drain_s, o["scans_dropped"].dump().c_str(),
      o["updates"].dump().c_str());
  std::printf(
      "octree insert           %.1f ms per scan (sampled mean), lag median %.0f max %.0f "
      "scans\n",
      insert_samples ? insert_ms_sum / insert_samples : 0.0, percentile(lag_samples, 0.5),
      percentile(lag_samples, 1.0));
  std::printf("octree size             %s nodes, %.1f MiB\n", o["nodes"].dump().c_str(),
              o["memory_bytes"].get<double>() / 1048576.0);
  std::printf("octree write lock       longest hold %.1f ms, %s holds over 50 ms\n",
              o["lock_hold_max_ms"].get<double>(), o["lock_holds_over_50ms"].dump().c_str());
  if (!thread_cpu.empty()) {
    std::printf("server CPU per scan    ");
    for (const char* name : {"octree-worker", "octree-apply", "ingest", "other", "total"})
      if (thread_cpu.contains(name)) std::printf(" %s %.2f", name, thread_cpu[name].get<double>());
    std::printf(" ms (on-CPU time of its threads over the run and the drain)\n");
  }
  std::printf("tile GET under load     median %.2f ms, p99 %.2f ms (%zu tiles)\n",
              percentile(tile_ms, 0.5), percentile(tile_ms, 0.99), tile_ms.size());
  if (pid > 0)
    std::printf("server RSS              peak %.0f MiB, now %.0f MiB\n",
                out["server_peak_rss_mib"].get<double>(), out["server_rss_mib"].get<double>());
  return failures == 0 ? 0 : 1;
}
