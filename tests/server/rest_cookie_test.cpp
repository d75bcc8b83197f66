// The report cookie's reading (issue 25, server/src/rest_support.h): the values of one name in a Cookie
// header as RFC 6265 has them, against cases worked by hand.
#include <gtest/gtest.h>

#include <string>
#include <vector>

#include "rest_support.h"

namespace astrocal::server {
namespace {

using Values = std::vector<std::string>;

TEST(ReportCookie, TheValuesOfOneNameAreReadInOrderTrimmedAndUnquoted) {
  const char* name = kReportTokenCookie;
  EXPECT_EQ(CookieValues("astrocal_report_token=abc", name), Values{"abc"});
  EXPECT_EQ(CookieValues("a=1; astrocal_report_token=abc; b=2", name), Values{"abc"});
  EXPECT_EQ(CookieValues("a=1;astrocal_report_token=abc", name), Values{"abc"});  // no space after ';'
  EXPECT_EQ(CookieValues("astrocal_report_token=abc \t; b=2", name), Values{"abc"}) << "trailing blanks";
  EXPECT_EQ(CookieValues(" astrocal_report_token = abc", name), Values{"abc"}) << "blanks around the name";
  EXPECT_EQ(CookieValues("astrocal_report_token=\"abc\"", name), Values{"abc"}) << "a quoted value";
  EXPECT_EQ(CookieValues("astrocal_report_token=a=b=", name), Values{"a=b="}) << "'=' in a value (base64)";
  // Several of one name (cookies of several paths): each non-empty one, the browser's order kept.
  EXPECT_EQ(CookieValues("astrocal_report_token=; astrocal_report_token=good", name), Values{"good"});
  EXPECT_EQ(CookieValues("astrocal_report_token=one; x=2; astrocal_report_token=two", name),
            (Values{"one", "two"}));
  // Other names, near misses and empty headers give nothing.
  EXPECT_TRUE(CookieValues("", name).empty());
  EXPECT_TRUE(CookieValues("astrocal_report_tokens=abc", name).empty());
  EXPECT_TRUE(CookieValues("xastrocal_report_token=abc", name).empty());
  EXPECT_TRUE(CookieValues("astrocal_report_token", name).empty()) << "no '='";
  EXPECT_TRUE(CookieValues(";;; ;", name).empty());
  EXPECT_TRUE(CookieValues("astrocal_report_token=\"\"", name).empty()) << "an empty quoted value";
}

}  // namespace
}  // namespace astrocal::server
