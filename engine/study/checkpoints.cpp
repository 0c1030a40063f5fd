// Per-case checkpoints of a running study (study.hpp, "Checkpoints"): what `silodyn run` and the
// HTTP service keep of each finished case, so that an interrupted study resumes without
// running its finished cases again.
#include <filesystem>

#include "study/study.hpp"

namespace silodyn::study {

namespace fs = std::filesystem;

std::string checkpoint_path(const std::string& dir, int index) {
  return (fs::path(dir) / (std::to_string(index) + ".h5")).string();
}

void write_checkpoint(const std::string& dir, const Study& st, const io::CaseRecord& c,
                      const std::string& version, const std::string& created_utc) {
  io::StudyRecord one;
  one.name = st.name;
  one.definition = st.definition.dump();
  one.case_count = int(st.cases.size());
  one.silodyn_version = version;
  one.created_utc = created_utc;
  one.cases.push_back(c);
  io::write_results(checkpoint_path(dir, c.index), one);  // atomic: temporary file + rename
}

Checkpoints read_checkpoints(const std::string& dir, const Study& st, const std::vector<int>& indices,
                             const std::string& version) {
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
      if (index < 0 || size_t(index) >= st.cases.size()) {
        why = "no such case in this study";
      } else if (r.cases.size() != 1 || r.cases[0].index != index || r.cases[0].name != st.cases[size_t(index)].name) {
        why = "another case's";
      } else if (r.name != st.name || r.definition != st.definition.dump()) {
        why = "another study's";
      } else if (r.cases[0].scene != st.cases[size_t(index)].scene_json.dump()) {
        // a default changed by an upgrade (the contact precision's "auto" in session 16) must not
        // leave one results file with two settings
        why = "it holds another scene than this build reads (a default changed)";
      } else if (!version.empty() && r.silodyn_version != version) {
        why = "written by silodyn " + r.silodyn_version + ", not this build (" + version + ")";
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

}  // namespace silodyn::study
