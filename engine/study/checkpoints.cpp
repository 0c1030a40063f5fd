// Per-case checkpoints of a running study (study.hpp, "Checkpoints"): what `silodyn run` and the
// HTTP service keep of each finished case, so that an interrupted study resumes without
// running its finished cases again.
#include <algorithm>
#include <filesystem>
#include <fstream>
#include <iterator>

#include "study/study.hpp"

namespace silodyn::study {

namespace fs = std::filesystem;

namespace {

// What a checkpoint must have been made with to be kept, beyond the case's scene: the build
// (the scene does not change when the code does) and a mesh tank's file content (the scene
// names the file only). Stored as the checkpoint's silodyn_version.
std::string stamp(const Case& c, const std::string& build) {
  std::string s = build;
  if (c.scene.tank.preset.empty() && c.scene.tank.shape == "mesh") {
    std::ifstream f(c.scene.tank.stl_file, std::ios::binary);
    const std::string bytes((std::istreambuf_iterator<char>(f)), std::istreambuf_iterator<char>());
    StateHasher h;
    h.add_bytes(bytes.data(), bytes.size());
    s += " stl " + hex64(h.value());
  }
  return s;
}

}  // namespace

std::string checkpoint_path(const std::string& dir, int index) {
  return (fs::path(dir) / (std::to_string(index) + ".h5")).string();
}

void write_checkpoint(const std::string& dir, const Study& st, const io::CaseRecord& c, const std::string& build,
                      const std::string& created_utc) {
  io::StudyRecord one = empty_record(st);
  one.silodyn_version = size_t(c.index) < st.cases.size() ? stamp(st.cases[size_t(c.index)], build) : build;
  one.created_utc = created_utc;
  one.cases.push_back(c);
  io::write_results(checkpoint_path(dir, c.index), one);  // atomic: temporary file + rename
}

Checkpoints read_checkpoints(const std::string& dir, const Study& st, const std::vector<int>& indices,
                             const std::string& build, bool check_build) {
  Checkpoints out;
  for (const int index : indices) {
    const std::string file = checkpoint_path(dir, index);
    std::error_code ec;
    if (!fs::is_regular_file(file, ec)) {
      out.missing.push_back(index);
      continue;
    }
    std::string why;
    try {
      io::StudyRecord r = io::read_results(file);
      if (r.name != st.name || r.definition != st.definition.dump()) {
        why = "another study's";
      } else if (index < 0 || size_t(index) >= st.cases.size() || r.cases.size() != 1 ||
                 r.cases[0].index != index || r.cases[0].name != st.cases[size_t(index)].name) {
        why = "another case's";
      } else if (r.cases[0].scene != st.cases[size_t(index)].scene_json.dump()) {
        // a default changed by an upgrade (the contact precision's "auto" in session 16) must not
        // leave one results file with two settings
        why = "it holds another scene than this build reads (a default changed)";
      } else if (check_build && r.silodyn_version != stamp(st.cases[size_t(index)], build)) {
        why = "made by another build of silodyn, or with another mesh file (\"" + r.silodyn_version + "\")";
      } else {
        out.kept.push_back(std::move(r.cases[0]));
        continue;
      }
    } catch (const Error& e) {
      why = e.what();
    }
    out.unusable.push_back({index, why});
  }
  return out;
}

void add_kept(io::StudyRecord& rec, std::vector<io::CaseRecord> kept) {
  for (auto& c : kept) rec.cases.push_back(std::move(c));
  std::sort(rec.cases.begin(), rec.cases.end(), [](const auto& a, const auto& b) { return a.index < b.index; });
}

io::StudyRecord empty_record(const Study& st) {
  io::StudyRecord r;
  r.name = st.name;
  r.definition = st.definition.dump();
  r.case_count = int(st.cases.size());
  return r;
}

io::CaseRecord not_run_record(const Case& c, const std::string& status, const std::string& error) {
  io::CaseRecord r;
  r.name = c.name;
  r.index = c.index;
  r.parameters = c.parameters.dump();
  r.scene = c.scene_json.dump();
  r.components = "[]";
  r.status = status;
  r.error = error;
  return r;
}

}  // namespace silodyn::study
