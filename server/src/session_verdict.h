// A session's verdict (SPEC §17, issue 25): one judgement of its progress, made where its progress is made
// (SessionManager::FillProgress) and so the same in every answer, watch and page.
#pragma once

#include "astrocal/v1/calibration.pb.h"
#include "config.h"

namespace astrocal::server {

// Sets p->verdict and p->verdict_reason from the rest of *p (state, condition, estimate, plan, solving) and
// idle_s, how long the session has had no packet. A CALIBRATED session keeps its calibration's verdict, set
// in its stored progress when it was stored (one stored before verdicts: ACCEPTED, said so).
void JudgeSession(double idle_s, const Limits& limits, v1::Progress* p);

// "45 s", "2 min 5 s", "3 h 12 min".
std::string DurationText(double seconds);

}  // namespace astrocal::server
